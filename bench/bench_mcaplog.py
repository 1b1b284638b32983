"""MCAP logging: control-thread cost of ``put``, loop jitter with a busy writer, sustained
writer throughput, and file size per hour at 1 kHz.

Writer process (shared-memory ring) and writer thread, side by side with writing
synchronously in the loop (the baseline). Targets (issue 6): ``put`` <= 5 us p99; sustained
>= 50 000 records/s.
"""

from __future__ import annotations

import itertools
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import Comparison, Stats, compare, report
from hil.config import LoggingConfig
from hil.mcapio import schemas
from hil.mcapio.filewriter import McapFile
from hil.mcapio.meta import run_metadata
from hil.mcapio.sink import open_sink

PERIOD_S = 0.001
FIFO_PRIORITY = 20


def cycle_record(seq: int, rng: np.random.Generator) -> dict:
    """A 25-field /hil/cycle record with noisy values (so compression is not flattered)."""
    w = 50.0 + float(rng.normal(0, 0.8))
    t = 1_000_000 * seq
    return {
        "seq": seq,
        "t_deadline_ns": t,
        "t_wake_ns": t + int(rng.integers(20_000, 90_000)),
        "t_sync_ns": t + int(rng.integers(90_000, 100_000)),
        "t_encoder_ns": t + int(rng.integers(200_000, 300_000)),
        "t_command_ns": t + int(rng.integers(300_000, 400_000)),
        "count": 8 * seq + int(rng.integers(-2, 3)),
        "count_unwrapped": 8 * seq,
        "rig_time_us": (seq * 1000) & 0xFFFF,
        "encoder_status": 1,
        "position_rad": seq * 0.785e-3,
        "speed_rad_s": w,
        "setpoint_rad_s": 50.0,
        "error_rad_s": 50.0 - w,
        "command_raw": float(rng.normal(1.0, 0.2)),
        "command_applied": float(rng.normal(1.0, 0.2)),
        "command_mode": 1,
        "saturated": False,
        "rate_limited": False,
        "anti_windup_active": False,
        "integrator_state": float(rng.normal(0.5, 0.01)),
        "compute_us": float(rng.normal(40, 5)),
        "lateness_us": float(rng.normal(60, 20)),
        "encoder_missing": False,
        "flags": 1,
    }


def frame_records(seq: int, rng: np.random.Generator) -> tuple[dict, dict]:
    base = {
        "is_extended_id": False,
        "is_remote_frame": False,
        "is_error_frame": False,
        "is_fd": False,
        "bitrate_switch": False,
        "error_state_indicator": False,
        "dlc": 8,
        "channel": "vcan0",
    }
    rx = {
        **base,
        "timestamp_s": 1.7655e9 + seq * 1e-3 + float(rng.uniform(0, 3e-4)),
        "arbitration_id": 0x121,
        "data": [int(b) for b in rng.integers(0, 256, 8)],
        "direction": "rx",
    }
    tx = {
        **base,
        "timestamp_s": 1.7655e9 + seq * 1e-3 + float(rng.uniform(3e-4, 5e-4)),
        "arbitration_id": 0x131,
        "data": [int(b) for b in rng.integers(0, 256, 8)],
        "direction": "tx",
    }
    return rx, tx


def _cfg(**kw) -> LoggingConfig:
    return LoggingConfig(**{"queue_size": 65536, **kw})


def bench_put(tmp: Path, rng: np.random.Generator) -> list[Comparison]:
    """Per-call cost of put in the caller's thread (writer busy meanwhile)."""
    recs = [cycle_record(i, rng) for i in range(2000)]
    out = []
    for kind in ("process", "thread"):
        case = open_sink(tmp, _cfg(), run_name=f"put_{kind}", writer=kind)
        base = open_sink(tmp, _cfg(), run_name="put_inline", writer="inline")

        next_case = itertools.cycle(recs).__next__
        next_base = itertools.cycle(recs).__next__

        def put_case(s=case, nxt=next_case) -> None:
            s.put("/hil/cycle", nxt())

        def put_base(s=base, nxt=next_base) -> None:
            s.put("/hil/cycle", nxt())

        c = compare(
            f"put, writer {kind}", put_case, "put, inline (sync write)", put_base,
            calls_per_round=2000, rounds=5, warmup=200,
        )  # fmt: skip
        r = case.close()
        base.close()
        c.extra["dropped"] = r.dropped
        out.append(c)
    return out


def _loop(sink, n: int, rng: np.random.Generator, speedup: int) -> tuple[np.ndarray, np.ndarray]:
    """A 1 kHz loop: sleep to the absolute deadline, then put ``speedup`` cycles' records
    (cycle + rx + tx each; speedup 10 is a 10x real-time sim's load). Lateness, put cost (ns)."""
    recs = [cycle_record(i, rng) for i in range(500)]
    frames = [frame_records(i, rng) for i in range(500)]
    late = np.empty(n, dtype=np.int64)
    cost = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    period = int(PERIOD_S * 1e9)
    deadline = clock() + 10 * period
    put = sink.put
    for k in range(n):
        while (left := deadline - clock()) > 0:
            time.sleep(left / 1e9)
        t0 = clock()
        late[k] = t0 - deadline
        for j in range(speedup):
            i = (k * speedup + j) % 500
            put("/hil/cycle", recs[i])
            rx, tx = frames[i]
            put("/can/rx", rx)
            put("/can/tx", tx)
        cost[k] = clock() - t0
        deadline += period
        now = clock()
        if now > deadline:  # overrun: skip missed deadlines, no catch-up burst
            deadline += ((now - deadline) // period + 1) * period
    return late, cost


def _realtime(on: bool) -> bool:
    """SCHED_FIFO for this thread, as the daemon runs on a rig PC (the loop sleeps ~90 % of the
    time, so this cannot starve the shared machine); False where not permitted."""
    try:
        if on:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        return False
    return True


class _NoSink:
    """The noise floor: the same loop with no logging at all."""

    def put(self, *args: object) -> bool:
        return True

    def close(self) -> None:
        pass


def bench_loop(
    tmp: Path, rng: np.random.Generator, switch_s: float, n: int, speedup: int, rounds: int = 3
) -> list[Comparison]:
    """Wake lateness of a 1 kHz loop, per writer; baseline: writing inline in the loop.

    Rounds alternate the writers (inline, thread, process, none) so the shared machine's
    noise falls on all of them; 'none' (no logging) shows that floor.
    """
    old = sys.getswitchinterval()
    sys.setswitchinterval(switch_s)
    fifo = _realtime(True)
    kinds = ("inline", "thread", "process", "none")
    late: dict[str, list] = {k: [] for k in kinds}
    cost: dict[str, list] = {k: [] for k in kinds}
    dropped = dict.fromkeys(kinds, 0)
    try:
        for _ in range(rounds):
            for kind in kinds:
                if kind == "none":
                    sink = _NoSink()
                else:
                    sink = open_sink(tmp, _cfg(), run_name=f"loop_{kind}", writer=kind)
                lt, ct = _loop(sink, n // rounds, rng, speedup)
                r = sink.close()
                dropped[kind] += r.dropped if r else 0
                late[kind].append(lt)
                cost[kind].append(ct)
    finally:
        sys.setswitchinterval(old)
        _realtime(False)
    lat = {k: np.concatenate(v) for k, v in late.items()}
    cst = {k: np.concatenate(v) / 1e3 for k, v in cost.items()}
    tag = f"{3 * speedup} rec/cycle, switch {switch_s * 1e3:g} ms{', FIFO' if fifo else ''}"

    def over(k: str) -> str:
        us = lat[k] / 1e3
        return f"{k} {(us > 500).sum()}/{(us > 1000).sum()}"

    out = []
    for kind in ("thread", "process"):
        c = Comparison(
            Stats.from_ns(f"lateness, {kind} writer, {tag}", lat[kind]),
            Stats.from_ns(f"lateness, inline writes, {tag}", lat["inline"]),
        )
        c.extra[f"put cost per cycle ({3 * speedup} records) median/p99 us"] = (
            f"{kind}: {np.median(cst[kind]):.1f}/{np.percentile(cst[kind], 99):.1f}; "
            f"inline: {np.median(cst['inline']):.1f}/{np.percentile(cst['inline'], 99):.1f}"
        )
        c.extra[f"cycles woken > 0.5 ms / > 1 ms late (of {lat[kind].size})"] = (
            f"{over(kind)}; {over('inline')}; no logging: {over('none')}"
        )
        c.extra["lateness without logging, median/p99 us"] = (
            f"{np.median(lat['none']) / 1e3:.1f}/{np.percentile(lat['none'], 99) / 1e3:.1f}"
        )
        c.extra["dropped"] = dropped[kind]
        out.append(c)
    return out


def bench_throughput(tmp: Path, rng: np.random.Generator, n: int) -> Comparison:
    """Sustained writer throughput: n records put as fast as possible, until close() is done."""
    recs = [cycle_record(i, rng) for i in range(2000)]
    times: dict[str, float] = {}
    for kind in ("process", "thread", "inline"):
        sink = open_sink(tmp, _cfg(queue_size=n + 16), run_name=f"tp_{kind}", writer=kind)
        t0 = time.perf_counter()
        cpu0 = time.thread_time()
        for i in range(n):
            sink.put("/hil/cycle", recs[i % 2000])
        t_put = time.perf_counter() - t0
        cpu_put = time.thread_time() - cpu0
        r = sink.close()
        dt = time.perf_counter() - t0
        assert r.dropped == 0 and r.counts["/hil/cycle"] == n, r
        times[kind] = dt
        times[kind + "_put"] = t_put
        # writer capacity from CPU time (robust on a loaded machine): records per CPU second
        times[kind + "_cpu"] = cpu_put + (
            time.thread_time() - cpu0 - cpu_put if kind == "inline" else r.writer_cpu_s
        )
        times[kind + "_put_cpu"] = cpu_put
    c = Comparison(
        Stats(
            "throughput: writer process, s per 1e5 records", 1, *(times["process"] * 1e11 / n,) * 4
        ),
        Stats("throughput: inline, s per 1e5 records", 1, *(times["inline"] * 1e11 / n,) * 4),
    )
    c.extra["records/s (process writer, end to end)"] = f"{n / times['process']:,.0f}"
    c.extra["records/s (thread writer, end to end)"] = f"{n / times['thread']:,.0f}"
    c.extra["records/s (inline, synchronous)"] = f"{n / times['inline']:,.0f}"
    c.extra["records/s accepted by put (process)"] = f"{n / times['process_put']:,.0f}"
    c.extra["writer capacity, records per CPU second: process writer"] = (
        f"{n / (times['process_cpu'] - times['process_put_cpu']):,.0f} "
        f"(producer side: {n / times['process_put_cpu']:,.0f} puts per CPU second)"
    )
    c.extra["writer capacity, records per CPU second: thread writer"] = (
        f"{n / (times['thread_cpu'] - times['thread_put_cpu']):,.0f}"
    )
    c.extra["records per CPU second: inline (serialise + write in the loop)"] = (
        f"{n / times['inline_cpu']:,.0f}"
    )
    c.extra["(times in the table are us per 1e5 records)"] = ""
    return c


def bench_size(tmp: Path, rng: np.random.Generator, seconds: float) -> Comparison:
    """File bytes per hour at 1 kHz: cycle + rx + tx frames, and cycles alone, per compression
    (chunks of 0.5 s, as the flush interval makes them)."""
    n = int(seconds / PERIOD_S)
    recs = [cycle_record(i, rng) for i in range(n)]
    frames = [frame_records(i, rng) for i in range(n)]
    sizes: dict[str, float] = {}
    per_chunk = int(0.5 / PERIOD_S)  # a running daemon closes a chunk every 0.5 s
    for comp in ("zstd", "lz4", "none"):
        for with_frames in (True, False):
            path = tmp / f"size_{comp}_{with_frames}.mcap"
            with open(path, "xb") as f:
                mf = McapFile(f, compression=comp, metadata={"hil": run_metadata()})
                for i in range(n):
                    t = 1_765_500_000_000_000_000 + i * 1_000_000
                    mf.write("/hil/cycle", recs[i], t)
                    if with_frames:
                        mf.write("/can/rx", frames[i][0], t)
                        mf.write("/can/tx", frames[i][1], t)
                    if i % per_chunk == per_chunk - 1:
                        mf.flush()
                mf.finish()
            sizes[f"{comp}{'+frames' if with_frames else ''}"] = (
                path.stat().st_size / seconds * 3600
            )
    json_us = []
    rec = recs[0]
    for _ in range(5000):
        t0 = time.perf_counter_ns()
        schemas.encode(rec)
        json_us.append(time.perf_counter_ns() - t0)
    c = Comparison(
        Stats("MB/hour at 1 kHz, zstd, cycle+rx+tx", 1, *(sizes["zstd+frames"] / 1e6,) * 4),
        Stats("MB/hour at 1 kHz, no compression", 1, *(sizes["none+frames"] / 1e6,) * 4),
    )
    for k, v in sizes.items():
        c.extra[f"MB/hour {k}"] = f"{v / 1e6:.1f} (bytes/cycle {v / 3600 / 1000:.0f})"
    c.extra["JSON encode of a 25-field record, median us"] = f"{np.median(json_us) / 1e3:.2f}"
    c.extra["raw JSON bytes of that record"] = len(schemas.encode(rec))
    c.extra["(table values are MB/hour)"] = ""
    return c


def main() -> None:
    rng = np.random.default_rng(6)
    with tempfile.TemporaryDirectory(prefix="bench_mcaplog_") as d:
        tmp = Path(d)
        comps = []
        comps += bench_put(tmp, rng)
        for speedup in (1, 10):
            for switch_s in (0.005, 0.0001):
                comps += bench_loop(tmp, rng, switch_s, 1200, speedup)
        comps.append(bench_throughput(tmp, rng, 100_000))
        comps.append(bench_size(tmp, rng, 10.0))
    report("mcaplog", comps)


if __name__ == "__main__":
    main()
