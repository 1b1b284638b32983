"""The log writer at 250 000 records/s (issue 12): its parts, each change, and the hand-off.

The record mix is a `hil sim` cycle's: one /hil/cycle record (33 fields, as
hil/daemon/loop.py `_cycle_record` builds it), /can/rx (ENCODER) and two /can/tx (SYNC,
COMMAND) frames, one /plant/state record (23 fields), with noisy values.

1. Writer capacity per configuration, records per CPU second of the writer's own work
   (ring decode + JSON + MCAP + compression), all configurations over the same records,
   alternated in rounds. The baseline is the first path: each record a pickled dict in its
   own ring frame, encoded by the stdlib's C JSON encoder in the writer, LeanWriter, zstd
   level 3. Then each change on its own and together: JSON at the hand-off, one frame per
   cycle written in one call, zstd level 1 (what ``put_many_wait``, lockstep ``hil sim``,
   sends now); and the batch ``put_many`` sends now (one orjson call, JSON cut out in the
   writer).
2. The parts alone, per record: pickle.loads of a dict, JSON (stdlib / orjson / msgspec),
   MCAP add_message (the ``mcap`` package's Writer against LeanWriter), compression levels.
3. End to end through a real ProcessSink: records/s until close() returned, and the writer
   process's records per CPU second (its own core).
4. The hand-off of a cycle's 5 records from the loop's thread (record building excluded):
   p50/p99 of one ``put_many`` now (one orjson batch, hil/mcapio/handoff.py) against the
   ``put_many`` before it (JSON per record, pickled) and the first path's five ``put``
   calls (pickled dicts), on a live ProcessSink whose writer drains meanwhile.
5. The live view (``--live``, hil/mcapio/live.py) against none, end to end as in 3: the
   writer process's records per CPU second and records/s, with the server and no client, a
   WebSocket client on loopback reading every channel, a subscribed client that never reads
   (its backlog fills and is dropped), and every cycle served (rate_hz 1000) to a reader.

``python -m bench.bench_writer`` (about 1-2 min; ``--live`` runs section 5 alone).
"""

from __future__ import annotations

import asyncio
import json
import os
import pickle
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.harness import Comparison, Stats, compare, report
from hil.config import LiveConfig, LoggingConfig
from hil.mcapio import handoff, schemas
from hil.mcapio.filewriter import McapFile
from hil.mcapio.mcapwriter import LeanWriter
from hil.mcapio.pump import Pump
from hil.mcapio.ring import Ring, create_memfd
from hil.mcapio.sink import open_sink
from hil.mcapio.topics import CAN_RX, CAN_TX, CYCLE, PLANT_STATE

CYCLES = 4000  # distinct cycles of records (20 000 records) per configuration and round
ROUNDS = 3
T0_NS = 1_797_595_586_000_000_000


def cycle_record(n: int, rng: np.random.Generator) -> dict:
    """A /hil/cycle record with every field ``ControlLoop._cycle_record`` writes."""
    w = 50.0 + float(rng.normal(0, 0.8))
    t = 1_000_000 * n
    cmd = float(rng.normal(1.0, 0.2))
    return {
        "seq": n,
        "t_deadline_ns": t,
        "t_wake_ns": t,
        "t_sync_ns": t,
        "t_encoder_ns": t,
        "t_command_ns": t,
        "plant_time_s": n * 1e-3,
        "count": 32 * n + int(rng.integers(-2, 3)),
        "count_unwrapped": 32 * n,
        "rig_time_us": (n * 1000) & 0xFFFF,
        "encoder_status": 1,
        "position_rad": n * 0.785e-3,
        "speed_rad_s": w,
        "reference_rad_s": 50.0,
        "setpoint_rad_s": 50.0,
        "error_rad_s": 50.0 - w,
        "command_raw": cmd,
        "command_applied": cmd,
        "command_mode": 1,
        "saturated": False,
        "drive_saturated": False,
        "rate_limited": False,
        "anti_windup_active": False,
        "integrator_state": float(rng.normal(24, 0.1)),
        "compute_us": float(rng.normal(18, 3)),
        "lateness_us": 0.0,
        "cycle_us": float(rng.normal(230, 30)),
        "encoder_missing": False,
        "missed_in_a_row": 0,
        "skipped_cycles": 0,
        "flags": 1,
        "state": "running",
    }


def plant_record(n: int, rng: np.random.Generator) -> dict:
    """A /plant/state record of the three-inertia rig (as the emulator's ``_encoder`` builds it)."""
    th = n * 0.05
    u = float(rng.normal(2.3, 0.3))
    return {
        "seq": n,
        "tick": n,
        "plant_time_s": n * 1e-3,
        "count": 3181 + n,
        "input": u,
        "enabled": True,
        "watchdog_tripped": False,
        "fault": False,
        "drive_saturated": False,
        "booted": False,
        "sync_lost": False,
        "time_s": n * 1e-3,
        "motor_angle_rad": th + float(rng.normal(0, 1e-3)),
        "motor_speed_rad_s": 51.0 + float(rng.normal(0, 0.5)),
        "gear_angle_rad": th - float(rng.uniform(0, 0.01)),
        "gear_speed_rad_s": 43.9 + float(rng.normal(0, 0.5)),
        "load_angle_rad": th - float(rng.uniform(0, 0.02)),
        "load_speed_rad_s": 43.8 + float(rng.normal(0, 0.5)),
        "backlash_deflection_rad": float(rng.uniform(-0.008, 0.008)),
        "backlash_contact": int(rng.integers(-1, 2)),
        "command": u,
        "applied_input": u,
        "load_torque_nm": 0.0,
    }


def frame(n: int, rng: np.random.Generator, can_id: int, direction: str, channel) -> dict:
    """A /can/* record as ``frame_record`` builds it."""
    return {
        "timestamp_s": 1797595586.0 + n * 1e-3 + float(rng.uniform(0, 3e-4)),
        "arbitration_id": can_id,
        "is_extended_id": False,
        "is_remote_frame": False,
        "is_error_frame": False,
        "is_fd": False,
        "bitrate_switch": False,
        "error_state_indicator": False,
        "dlc": 8,
        "data": [int(b) for b in rng.integers(0, 256, 8)],
        "direction": direction,
        **({} if channel is None else {"channel": channel}),  # omitted when None, as there
    }


def cycles(n: int, rng: np.random.Generator) -> list[list[tuple[str, dict, int]]]:
    """``n`` cycles, each the 5 ``(topic, record, log_time_ns)`` items of one `hil sim` cycle."""
    out = []
    for k in range(n):
        t = T0_NS + k * 1_000_000
        out.append(
            [
                (CAN_TX, frame(k, rng, 0x080, "tx", None), t),  # SYNC
                (CAN_RX, frame(k, rng, 0x121, "rx", "hil-sim"), t),  # ENCODER
                (PLANT_STATE, plant_record(k, rng), t),
                (CAN_TX, frame(k, rng, 0x131, "tx", None), t),  # COMMAND
                (CYCLE, cycle_record(k, rng), t),
            ]
        )
    return out


# --- 1. writer capacity per configuration ------------------------------------------------


def stdlib_encode(record: dict) -> bytes:
    """Today's encoder: the stdlib's C encoder (schemas.encode before orjson), exact fallback."""
    try:
        return schemas._ENCODE(record).encode()
    except (ValueError, TypeError):
        return schemas.encode(record)


def _frames_today(batch: list) -> list[tuple[bytes, int]]:
    """Today's ring traffic: one pickled (topic, t, dict) per record."""
    return [(pickle.dumps([(tp, t, r)], 5), 1) for cyc in batch for tp, r, t in cyc]


def _frames_pickled_batches(batch: list) -> list[tuple[bytes, int]]:
    """One pickled frame of dicts per cycle (put_many without encoding at the hand-off)."""
    return [(pickle.dumps([(tp, t, r) for tp, r, t in cyc], 5), len(cyc)) for cyc in batch]


def _frames_encoded(batch: list) -> list[tuple[bytes, int]]:
    """One frame per cycle of (topic, t, JSON bytes): put_many_wait's (and put_many's before
    the batch)."""
    out = []
    for cyc in batch:
        items = [(tp, t, schemas.encode(r)) for tp, r, t in cyc]
        out.append((pickle.dumps(items, 5), len(items)))
    return out


def _frames_batch(batch: list) -> list[tuple[bytes, int]]:
    """put_many's frames now: one orjson call per cycle (hil.mcapio.handoff), each record's
    JSON cut out in the writer."""
    out = []
    for cyc in batch:
        data = handoff.encode_batch(cyc, T0_NS)
        assert data is not None
        out.append((data, len(cyc)))
    return out


class _StdlibPump(Pump):
    """Today's writer: dict records encoded with the stdlib encoder."""

    def handle(self, item: object) -> None:
        topic, t, record = item  # type: ignore[misc]
        self.handled += 1
        self.mf.write_encoded(topic, stdlib_encode(record), t)
        self.written += 1


CONFIGS = {
    # name: (ring frames, pump class, zstd level)
    "today: pickled dict per record, stdlib json, LeanWriter, zstd 3": (
        _frames_today,
        _StdlibPump,
        3,
    ),
    "+ orjson in the writer (pickled dicts)": (_frames_today, Pump, 3),
    "+ one frame per cycle (pickled dicts, orjson)": (_frames_pickled_batches, Pump, 3),
    "JSON at the hand-off, one frame per cycle, zstd 3": (_frames_encoded, Pump, 3),
    "JSON at the hand-off, one frame per cycle, zstd 1 (put_many_wait: hil sim)": (
        _frames_encoded,
        Pump,
        1,
    ),
    "one orjson batch per cycle, JSON cut out in the writer, zstd 1 (put_many: the loop)": (
        _frames_batch,
        Pump,
        1,
    ),
}


def _writer_cpu(tmp: Path, frames: list, pump_cls: type, level: int) -> tuple[float, int]:
    """CPU seconds the writer side spends on ``frames`` (ring drain to closed file), bytes."""
    cap = sum(len(p) + 8 for p, _ in frames) + 4096
    n_rec = sum(k for _, k in frames)
    fd = create_memfd(cap)
    producer, consumer = Ring(fd, cap, n_rec + 1), Ring(fd, cap, n_rec + 1)
    os.close(fd)
    for payload, k in frames:
        assert producer.push(payload, k)
    path = tmp / f"cap_{time.perf_counter_ns()}.mcap"
    with open(path, "xb", buffering=1 << 20) as f:
        c0 = time.thread_time()
        mf = McapFile(f, compression="zstd", flush_interval_s=0.5, zstd_level=level)
        pump = pump_cls(mf, lambda: 0)
        while consumer.drain_frames(pump.handle_frame, limit=1 << 30):
            pass
        mf.finish()
        cpu = time.thread_time() - c0
    assert pump.written == n_rec, (pump.written, n_rec)
    size = path.stat().st_size
    path.unlink()
    producer.close()
    consumer.close()
    return cpu, size


def bench_capacity(tmp: Path, batch: list) -> list[Comparison]:
    n_rec = sum(len(c) for c in batch)
    frames = {name: fn(batch) for name, (fn, _, _) in CONFIGS.items()}
    cpu: dict[str, list[float]] = {name: [] for name in CONFIGS}
    size: dict[str, int] = {}
    for _ in range(ROUNDS):
        for name, (_, pump_cls, level) in CONFIGS.items():
            c, size[name] = _writer_cpu(tmp, frames[name], pump_cls, level)
            cpu[name].append(c)
    base_name = next(iter(CONFIGS))
    base = Stats("writer, " + base_name, ROUNDS, *_per_record_us(cpu[base_name], n_rec))
    out = []
    for name in list(CONFIGS)[1:]:
        c = Comparison(Stats("writer, " + name, ROUNDS, *_per_record_us(cpu[name], n_rec)), base)
        c.extra["records per CPU second (median round)"] = (
            f"{n_rec / np.median(cpu[name]):,.0f}; today's {n_rec / np.median(cpu[base_name]):,.0f}"
        )
        c.extra["bytes per cycle in the file"] = (
            f"{size[name] / len(batch):.0f}; today's {size[base_name] / len(batch):.0f}"
        )
        out.append(c)
    out[-1].extra["(times are CPU us per record; min/median/p99/max over rounds)"] = ""
    return out


def _per_record_us(cpu_s: list[float], n: int) -> tuple[float, float, float, float]:
    us = np.array(cpu_s) * 1e6 / n
    return float(us.min()), float(np.median(us)), float(np.percentile(us, 99)), float(us.max())


# --- 2. the parts alone ----------------------------------------------------------------------


def bench_parts(tmp: Path, batch: list) -> list[Comparison]:
    recs = [(tp, r) for cyc in batch[:1000] for tp, r, _ in cyc]
    cyc_recs = [r for tp, r in recs if tp == CYCLE]
    it = iter(range(1 << 62))

    def nxt(seq: list):
        return seq[next(it) % len(seq)]

    out = [
        compare(
            "orjson (schemas.encode), 33-field cycle",
            lambda: schemas.encode(nxt(cyc_recs)),
            "stdlib C encoder, same record",
            lambda: stdlib_encode(nxt(cyc_recs)),
            calls_per_round=2000,
            rounds=5,
        )
    ]
    try:
        import msgspec

        enc = msgspec.json.Encoder().encode
        out.append(
            compare(
                "msgspec.json, 33-field cycle",
                lambda: enc(nxt(cyc_recs)),
                "orjson (schemas.encode), same record",
                lambda: schemas.encode(nxt(cyc_recs)),
                calls_per_round=2000,
                rounds=5,
            )
        )
    except ImportError:
        pass
    mix = [r for _, r in recs]
    out.append(
        compare(
            "orjson (schemas.encode), the cycle's mix",
            lambda: schemas.encode(nxt(mix)),
            "stdlib C encoder, the cycle's mix",
            lambda: stdlib_encode(nxt(mix)),
            calls_per_round=2000,
            rounds=5,
        )
    )
    pickled = [pickle.dumps([(CYCLE, 0, r)], 5) for r in cyc_recs]
    encoded = [pickle.dumps([(CYCLE, 0, schemas.encode(r))], 5) for r in cyc_recs]
    out.append(
        compare(
            "pickle.loads of (topic, t, JSON bytes)",
            lambda: pickle.loads(nxt(encoded)),
            "pickle.loads of (topic, t, 33-field dict)",
            lambda: pickle.loads(nxt(pickled)),
            calls_per_round=2000,
            rounds=5,
        )
    )
    out.append(_bench_mcap_writers(tmp, [schemas.encode(r) for r in mix]))
    return out


def _bench_mcap_writers(tmp: Path, datas: list[bytes]) -> Comparison:
    """add_message per record: LeanWriter against the mcap package's Writer (zstd, 1 MB chunks)."""
    from mcap.writer import CompressionType, Writer

    lean_f = open(tmp / "lean.mcap", "wb")  # noqa: SIM115
    lib_f = open(tmp / "lib.mcap", "wb")  # noqa: SIM115
    lean = LeanWriter(lean_f, chunk_size=1 << 20)
    lean.start()
    lib = Writer(lib_f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    lib.start()
    sid = lean.register_schema("s", "jsonschema", b"{}")
    cid = lean.register_channel("/t", "json", sid)
    lsid = lib.register_schema("s", "jsonschema", b"{}")
    lcid = lib.register_channel("/t", "json", lsid)
    k = iter(range(1 << 62))

    def add_lean() -> None:
        i = next(k)
        lean.add_message(cid, T0_NS + i, datas[i % len(datas)], T0_NS + i, i & 0xFFFFFFFF)

    def add_lib() -> None:
        i = next(k)
        lib.add_message(lcid, T0_NS + i, datas[i % len(datas)], T0_NS + i, i & 0xFFFFFFFF)

    c = compare(
        "MCAP add_message, LeanWriter",
        add_lean,
        "MCAP add_message, mcap.writer.Writer",
        add_lib,
        calls_per_round=5000,
        rounds=6,
    )
    lean.finish()
    lib.finish()
    lean_f.close()
    lib_f.close()
    c.extra["(chunk compression included as it falls: one chunk per ~2600 records)"] = ""
    return c


# --- 3. end to end ---------------------------------------------------------------------------


def bench_end_to_end(tmp: Path, batch: list, repeat: int) -> Comparison:
    """A real ProcessSink fed with put_many_wait (lossless, as a lockstep sim does)."""
    n_rec = sum(len(c) for c in batch) * repeat
    walls, cpus = [], []
    for _ in range(ROUNDS):
        sink = open_sink(tmp, LoggingConfig(queue_size=1 << 16), run_name="e2e", writer="process")
        t0 = time.perf_counter()
        for _ in range(repeat):
            for cyc in batch:
                assert sink.put_many_wait(cyc, 5.0)
        r = sink.close()
        walls.append(time.perf_counter() - t0)
        assert r.complete and r.records_written == n_rec and r.dropped == 0, r
        cpus.append(r.writer_cpu_s)
    rate = [n_rec / w for w in walls]
    cap = [n_rec / c for c in cpus]
    c = Comparison(
        Stats("end to end, records/s (process writer)", ROUNDS, min(rate), *(np.median(rate),) * 2, max(rate)),
        Stats("writer process, records per CPU second", ROUNDS, min(cap), *(np.median(cap),) * 2, max(cap)),
    )  # fmt: skip
    c.extra["(values are records/s, not us)"] = f"{n_rec} records per round"
    return c


# --- 4. the hand-off ---------------------------------------------------------------------------


def bench_handoff(tmp: Path, batch: list) -> list[Comparison]:
    """One put_many of a cycle's 5 records now (one orjson call for the batch) against the
    put_many before it (each record through ``schemas.encode``, the list pickled), and the
    first path's 5 puts of pickled dicts, on the same live sink whose writer drains meanwhile.
    Also with every log time None (a wall-clock run: "now" at the hand-off)."""
    sink = open_sink(tmp, LoggingConfig(queue_size=1 << 18), run_name="handoff", writer="process")
    ring = sink._ring
    push = ring.push
    it = iter(range(1 << 62))
    wall = [[(tp, r, None) for tp, r, _ in cyc] for cyc in batch]

    def nxt(cycles: list = batch) -> list:
        return cycles[next(it) % len(cycles)]

    def first() -> None:  # ProcessSink.put at first: pickle.dumps + push, per record
        for tp, r, t in nxt():
            push(pickle.dumps([(tp, t, r)], 5), 1)

    def before(cycles: list = batch) -> None:  # put_many before the batch: JSON per record
        items = nxt(cycles)
        now = time.time_ns()
        frame = [(tp, now if t is None else t, schemas.encode(r)) for tp, r, t in items]
        push(pickle.dumps(frame, 5), len(items))

    put_many = sink.put_many
    put = sink.put

    def five_puts() -> None:
        for tp, r, t in nxt():
            put(tp, r, t)

    kw = {"calls_per_round": 1000, "rounds": 10, "warmup": 200}
    a = compare(
        "hand-off now: put_many, 5 records (one orjson batch)",
        lambda: put_many(nxt()),
        "before: put_many, 5 records (JSON per record, pickled)",
        before,
        **kw,
    )
    w = compare(
        "the same, log times None (wall clock): now",
        lambda: put_many(nxt(wall)),
        "before",
        lambda: before(wall),
        **kw,
    )
    b = compare("5 x put now", five_puts, "first path: 5 x put (pickled dicts)", first, **kw)
    r = sink.close()
    a.extra["dropped (must be 0)"] = r.dropped
    return [a, w, b]


# --- 5. the live view ---------------------------------------------------------------------------

LIVE_CASES = {
    # name: (serve, rate_hz, client: None / "read" / "stall")
    "no --live": (False, 50.0, None),
    "--live, no client": (True, 50.0, None),
    "--live, a client reading every channel": (True, 50.0, "read"),
    "--live, a subscribed client that never reads": (True, 50.0, "stall"),
    "--live at rate_hz 1000 (every cycle), a reading client": (True, 1000.0, "read"),
}


class _Client:
    """A Foxglove WebSocket client on loopback in a thread: subscribes to every channel, then
    reads (counting messages) or never reads, until stopped."""

    def __init__(self, port: int, mode: str) -> None:
        self.port, self.mode = port, mode
        self.received = 0
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()
        if not self.subscribed.wait(30):
            raise RuntimeError("the live view's client could not subscribe")

    async def _run(self) -> None:
        import websockets

        url = f"ws://127.0.0.1:{self.port}"
        protocols = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
        async with websockets.connect(url, subprotocols=protocols, max_size=None) as ws:
            channels: dict[str, int] = {}
            while len(channels) < 5:
                msg = json.loads(await ws.recv())
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
            subs = [{"id": i, "channelId": c} for i, c in enumerate(channels.values())]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            await asyncio.sleep(0.2)
            self.subscribed.set()
            while not self._stop.is_set():
                if self.mode == "read":
                    try:
                        await asyncio.wait_for(ws.recv(), 0.1)
                        self.received += 1
                    except TimeoutError:
                        pass
                    except websockets.ConnectionClosed:  # the sink closed: the server stopped
                        return
                else:
                    await asyncio.sleep(0.05)
            ws.transport.abort()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _live_round(tmp: Path, batch: list, repeat: int, case: tuple) -> tuple[float, float, int]:
    """One end-to-end round: (wall s, writer CPU s, messages the client received)."""
    from hil.mcapio.live import writer_args

    serve, rate_hz, client_mode = case
    live = writer_args(LiveConfig(port=_free_port(), rate_hz=rate_hz), 0.001) if serve else None
    sink = open_sink(tmp, LoggingConfig(queue_size=1 << 16), run_name="live", live=live)
    client = _Client(live["port"], client_mode) if live and client_mode else None
    n_rec = sum(len(c) for c in batch) * repeat
    t0 = time.perf_counter()
    for _ in range(repeat):
        for cyc in batch:
            assert sink.put_many_wait(cyc, 5.0)
    r = sink.close()
    wall = time.perf_counter() - t0
    received = 0
    if client is not None:
        client.stop()
        received = client.received
    assert r.complete and r.records_written == n_rec and r.dropped == 0, r
    return wall, r.writer_cpu_s, received


def bench_live(tmp: Path, batch: list, repeat: int) -> list[Comparison]:
    n_rec = sum(len(c) for c in batch) * repeat
    walls: dict[str, list[float]] = {k: [] for k in LIVE_CASES}
    cpus: dict[str, list[float]] = {k: [] for k in LIVE_CASES}
    got: dict[str, list[int]] = {k: [] for k in LIVE_CASES}
    for _ in range(ROUNDS):
        for name, case in LIVE_CASES.items():
            w, c, k = _live_round(tmp, batch, repeat, case)
            walls[name].append(w)
            cpus[name].append(c)
            got[name].append(k)
    base_name = next(iter(LIVE_CASES))
    base = Stats("writer, " + base_name, ROUNDS, *_per_record_us(cpus[base_name], n_rec))
    out = []
    for name in list(LIVE_CASES)[1:]:
        c = Comparison(Stats("writer, " + name, ROUNDS, *_per_record_us(cpus[name], n_rec)), base)
        c.extra["writer records per CPU second (median round)"] = (
            f"{n_rec / np.median(cpus[name]):,.0f}; without --live "
            f"{n_rec / np.median(cpus[base_name]):,.0f}"
        )
        c.extra["end to end records/s (median round)"] = (
            f"{n_rec / np.median(walls[name]):,.0f}; without --live "
            f"{n_rec / np.median(walls[base_name]):,.0f}"
        )
        if LIVE_CASES[name][2] == "read":
            c.extra["messages the client received per round (median)"] = int(np.median(got[name]))
        out.append(c)
    out[-1].extra[f"(CPU us per record; {n_rec} records per round, 5 per cycle)"] = ""
    return out


def main() -> None:
    rng = np.random.default_rng(12)
    batch = cycles(CYCLES, rng)
    if "--live" in sys.argv[1:]:
        with tempfile.TemporaryDirectory(prefix="bench_writer_") as d:
            comps = bench_live(Path(d), batch, repeat=10)
        print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        report("writer_live", comps)
        return
    with tempfile.TemporaryDirectory(prefix="bench_writer_") as d:
        tmp = Path(d)
        comps = bench_capacity(tmp, batch)
        comps += bench_parts(tmp, batch)
        comps.append(bench_end_to_end(tmp, batch, repeat=10))
        comps += bench_handoff(tmp, batch)
        comps += bench_live(tmp, batch, repeat=10)
    print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    report("writer", comps)


if __name__ == "__main__":
    main()
