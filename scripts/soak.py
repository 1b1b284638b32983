"""A soak of the operated daemon (`make soak`): an hour of `hil sim --wall-clock`, watched.

Runs scripts/soak.yaml (or CONFIG) paced by the wall clock, armed, with its control socket,
for SOAK_S seconds (default 3600 at the config's period, 1 ms): the daemon loop and the
emulator in one process on the in-process channel, the log writer in its own process (the
host has no vcan and python-can has no cross-process bus but udp_multicast, which this
project never uses, so `hil emulate` + `hil run` as two processes needs the VM: there, run
with `--config` a 10 ms vcan config). Every 30 s the setpoint changes through `hil ctl`;
`status` is polled once a second and the daemon's resident memory (/proc/PID/status VmRSS)
read; a FAULT is counted, then `reset` and `arm` so the soak goes on. Then `shutdown`, and
the log is read back for the verdict:

- lost records: every deadline index from the first cycle to the last is a /hil/cycle
  record or a deadline the loop said it skipped (the next record's ``skipped_cycles``), no
  seq twice; the writer's own counters (status ``log.dropped``, the summary's
  ``log_dropped``, the final /hil/stats) are 0 and the log is complete;
- unexpected faults: supervisor transitions into ``fault`` (events at level >= 4); 0;
- RSS slope (of the daemon process, emulator included, and of its log writer child): a
  least-squares line through the samples after the first minute (start-up
  allocations), kB/hour; flat when the growth it predicts over the run is under
  :data:`MAX_GROWTH_KB` (a daemon that grows dies in days);
- timing per 5-minute window from the run's own /hil/cycle records: wake lateness
  (``lateness_us``) and wake-to-COMMAND (``cycle_us``), median, p99, p99.9, max;
  overruns and skipped deadlines;
- the seq wrap: SYNC/COMMAND carry seq mod 2^16 (drivers/protocol.py SEQ_MODULUS, 16 bits in
  the DBC); at 1 kHz it wraps every 65.5 s. Crossed: the last seq is past the modulus
  ``wraps`` times and the emulator saw as many; handled: around every wrap the daemon's
  cycles have their ENCODER and the emulator's own tick count (/plant/state ``tick``)
  steps as the wire seq does (no re-anchor).

    python scripts/soak.py [--seconds S] [--config CONFIG] [--keep DIR] [--json]
    python scripts/soak.py --analyse DIR [--json]   # the verdict of a kept run again

Exit 1 on a failed verdict.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SOAK_CONFIG = ROOT / "scripts" / "soak.yaml"
#: largest RSS growth over the run the fitted slope may predict and still be "flat"
MAX_GROWTH_KB = 5 * 1024
#: the timing window of the report
WINDOW_S = 300.0
#: RSS samples before this are start-up (imports, first allocations): not fitted
RSS_SETTLE_S = 60.0
SAMPLES = "soak-samples.json"
SUMMARY = "soak-daemon.json"


def rss_kb(pid: int) -> int:
    """The process's resident set (VmRSS), kB; 0 once it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def children(pid: int) -> list[int]:
    """The process's child pids (the log writer of `hil sim`)."""
    out = []
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        with open(f) as fh:
            out += [int(x) for x in fh.read().split()]
    return out


def start_daemon(seconds: float, config: Path, log_dir: Path) -> tuple[subprocess.Popen, Path]:
    """`hil sim CONFIG --wall-clock --arm` with its socket in ``log_dir``; waits for the socket."""
    sock = log_dir / "ctl.sock"
    cmd = [sys.executable, "-m", "hil", "sim", str(config), "--wall-clock", "--arm"]
    cmd += ["--ctl-socket", str(sock), "--duration", str(seconds + 120)]
    cmd += ["--json", "-q", "--log-dir", str(log_dir)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    while not sock.exists():
        if proc.poll() is not None:
            raise SystemExit(f"the daemon ended at start: status {proc.returncode}")
        time.sleep(0.1)
    return proc, sock


def watch(proc: subprocess.Popen, sock: Path, seconds: float) -> dict:
    """Poll status once a second for ``seconds``: RSS, states, faults (reset and re-armed)."""
    from hil.commands.ctl import CtlClient

    samples: list[tuple[float, int]] = []
    writer: list[tuple[float, int]] = []
    states: set[str] = set()
    faults: list[dict] = []
    cycles: list[tuple[float, int]] = []
    last_dropped = 0
    t0 = time.monotonic()
    last_change = last_line = -1
    with CtlClient(sock, timeout_s=10.0) as c:
        while (t := time.monotonic() - t0) < seconds:
            st = c.request({"cmd": "status"})
            states.add(st["state"])
            samples.append((t, rss_kb(proc.pid)))
            writer.append((t, sum(rss_kb(p) for p in children(proc.pid))))
            cycles.append((t, st["cycles"]))
            last_dropped = st["log"]["dropped"]
            if st["state"] == "fault":
                faults.append({"t_s": round(t, 1), "cause": st["cause"]})
                c.request({"cmd": "reset"})
                c.request({"cmd": "arm"})
            if int(t) // 30 != last_change:
                last_change = int(t) // 30
                c.request({"cmd": "setpoint", "value": 30.0 + 20.0 * (last_change % 3)})
            if int(t) // 60 != last_line:
                last_line = int(t) // 60
                print(
                    f"soak {t:5.0f} s: {st['state']}, cycles {st['cycles']}, "
                    f"RSS {samples[-1][1] / 1024:.1f} MB, dropped {last_dropped}",
                    flush=True,
                )
            time.sleep(1.0)
        c.request({"cmd": "shutdown"})
    return {
        "rss": samples,
        "writer_rss": writer,
        "states": sorted(states),
        "faults_seen": faults,
        "status_cycles": cycles,
        "status_log_dropped": last_dropped,
    }


def run(seconds: float, config: Path, log_dir: Path) -> None:
    """The soak itself: the daemon run and watched; samples and summary kept in ``log_dir``."""
    proc, sock = start_daemon(seconds, config, log_dir)
    try:
        watched = watch(proc, sock, seconds)
    except BaseException:
        proc.terminate()
        raise
    out, _ = proc.communicate(timeout=600)
    watched["seconds"] = seconds
    watched["exit_status"] = proc.returncode
    (log_dir / SAMPLES).write_text(json.dumps(watched))
    (log_dir / SUMMARY).write_text(out)


# --- the verdict, from the kept files ---------------------------------------------------


def rss_slope_kb_per_h(samples: list[tuple[float, int]]) -> float | None:
    """Least-squares slope of RSS over time after the settling minute, kB/hour."""
    pts = [(t, kb) for t, kb in samples if t >= RSS_SETTLE_S and kb > 0]
    if len(pts) < 2:
        return None
    t, kb = np.array(pts, dtype=float).T
    return float(np.polyfit(t / 3600.0, kb, 1)[0])


def seq_accounting(seq: np.ndarray, skipped: np.ndarray) -> dict:
    """Every deadline between the first and last cycle logged or said skipped, none twice.

    ``seq`` and ``skipped`` are the /hil/cycle records' fields in log order."""
    gaps = np.diff(seq) - 1  # deadlines between two consecutive records
    unexplained = gaps - skipped[1:]
    return {
        "first_seq": int(seq[0]),
        "last_seq": int(seq[-1]),
        "cycle_records": len(seq),
        "skipped_deadlines": int(skipped[1:].sum()),
        "duplicate_or_backwards": int((gaps < 0).sum()),
        "lost_records": int(unexplained[unexplained > 0].sum()),
        "ok": bool((unexplained == 0).all()),
    }


def seq_wraps(
    cyc: dict[str, np.ndarray], plant: np.ndarray, modulus: int, max_catch_up: int
) -> dict:
    """The wire seq's wraps crossed, and each handled by both sides.

    ``plant`` is the emulator's /plant/state ``(seq, tick)`` pairs: ``seq`` is the wire's
    (mod ``modulus``), ``tick`` its own unwrapped count. Handled: where the wire seq wraps,
    the emulator's tick advances by the seq's modular step (no re-anchor, no catch-up
    clamp), and the daemon's cycles around the wrap have their ENCODER. A step beyond
    ``max_catch_up`` ticks (rig.max_sync_catch_up_s / T: a stall) is clamped to it, the
    documented re-anchor, and counted apart."""
    seq, missing = cyc["seq"], cyc["encoder_missing"]
    daemon_wraps = list(range(modulus, int(seq[-1]) + 1, modulus))
    bad = []
    for w in daemon_wraps:
        near = (seq >= w - 2) & (seq <= w + 2)
        if missing[near].any():
            bad.append(w)
    wire, tick = plant[:, 0], plant[:, 1]
    at = np.flatnonzero(np.diff(wire) < 0) + 1  # where the emulator saw the wire seq wrap
    step = (wire[at] - wire[at - 1]) % modulus
    rig_bad = int((tick[at] - tick[at - 1] != np.minimum(step, max_catch_up)).sum())
    return {
        "seq_bits": modulus.bit_length() - 1,
        "wraps_crossed": len(daemon_wraps),
        "wraps_seen_by_emulator": len(at),
        "wraps_without_encoder": bad,
        "wraps_mishandled_by_emulator": rig_bad,
        "wraps_in_a_stall_clamped": int((step > max_catch_up).sum()),
        "ok": len(daemon_wraps) > 0 and len(at) == len(daemon_wraps) and not bad and not rig_bad,
    }


def pct(x: np.ndarray) -> dict:
    """Median, p99, p99.9 and max of ``x`` (us), rounded for the table."""
    if x.size == 0:
        return {}
    q = np.percentile(x, [50, 99, 99.9])
    return {
        "median": round(q[0], 1),
        "p99": round(q[1], 1),
        "p99.9": round(q[2], 1),
        "max": round(float(x.max()), 1),
    }


def timing_windows(cyc: dict[str, np.ndarray], period_s: float) -> list[dict]:
    """Timing per :data:`WINDOW_S` of deadlines (window k: seq in [k, k+1) * WINDOW_S / T)."""
    per = round(WINDOW_S / period_s)
    out = []
    for k in range(int(cyc["seq"][-1]) // per + 1):
        w = (cyc["seq"] >= k * per) & (cyc["seq"] < (k + 1) * per)
        if not w.any():
            continue
        out.append(
            {
                "window_min": f"{k * WINDOW_S / 60:.0f}-{(k + 1) * WINDOW_S / 60:.0f}",
                "cycles": int(w.sum()),
                "lateness_us": pct(cyc["lateness_us"][w]),
                "wake_to_command_us": pct(cyc["cycle_us"][w]),
                "overruns": int((cyc["skipped_cycles"][w] > 0).sum()),
                "skipped_deadlines": int(cyc["skipped_cycles"][w].sum()),
            }
        )
    return out


def read_log(paths: list[Path]) -> tuple[dict[str, np.ndarray], np.ndarray, list, list]:
    """/hil/cycle fields as arrays, /plant/state seqs, /hil/events, /hil/stats of the run."""
    from hil.mcapio.reader import PartsReader
    from hil.replay.fastread import decode, messages

    keys = ("seq", "skipped_cycles", "lateness_us", "cycle_us", "encoder_missing")
    cols: dict[str, list] = {k: [] for k in keys}
    plant, events, stats = [], [], []
    topics = ("/hil/cycle", "/plant/state", "/hil/events", "/hil/stats")
    for topic, _, data in messages(PartsReader(paths), topics):
        rec = decode(data)
        if topic == "/hil/cycle":
            for k in keys:
                cols[k].append(rec.get(k, np.nan if k.endswith("_us") else 0))
        elif topic == "/plant/state":
            plant.append((rec["seq"], rec["tick"]))
        elif topic == "/hil/events":
            events.append(rec)
        else:
            stats.append(rec)
    cyc = {k: np.array(v) for k, v in cols.items()}
    return cyc, np.array(plant, dtype=np.int64).reshape(-1, 2), events, stats


def analyse(log_dir: Path) -> dict:
    """The verdict of a kept soak folder (its samples, the daemon's summary, the log)."""
    from drivers.protocol import SEQ_MODULUS
    from hil.mcapio.reader import parts_of

    watched = json.loads((log_dir / SAMPLES).read_text())
    summary = json.loads((log_dir / SUMMARY).read_text())
    cyc, plant_seq, events, stats = read_log(parts_of(summary["log"]))
    faults = [e["message"] for e in events if e["level"] >= 4]
    slope = rss_slope_kb_per_h(watched["rss"])
    w_slope = rss_slope_kb_per_h(watched["writer_rss"])
    hours = watched["seconds"] / 3600.0
    flat = all(x is not None and abs(x) * hours < MAX_GROWTH_KB for x in (slope, w_slope))
    seqs = seq_accounting(cyc["seq"], cyc["skipped_cycles"])
    writer = {
        "log_complete": summary["log_complete"],
        "log_dropped": summary["log_dropped"],
        "status_log_dropped": watched["status_log_dropped"],
        "stats_log_dropped": stats[-1].get("log_dropped") if stats else None,
        "log_records": summary["log_records"],
        "log_parts": len(summary["log_parts"]),
    }
    writer_ok = writer["log_complete"] and not (
        writer["log_dropped"] or writer["status_log_dropped"] or writer["stats_log_dropped"]
    )
    from hil.config import load_config

    cfg = load_config(summary["config"])
    catch_up = max(1, int(cfg.rig.max_sync_catch_up_s / cfg.timing.period_s + 1e-9))
    wraps = seq_wraps(cyc, plant_seq, SEQ_MODULUS, catch_up)
    rss = [kb for _, kb in watched["rss"]]
    w_rss = [kb for _, kb in watched["writer_rss"]]
    verdict = {
        "no_lost_records": seqs["ok"] and writer_ok,
        "no_faults": not faults and not watched["faults_seen"],
        "rss_flat": flat,
        "seq_wrap": wraps["ok"],
        "exit_status_0": watched["exit_status"] == 0,
    }
    return {
        "ok": all(verdict.values()),
        "verdict": verdict,
        "seconds": watched["seconds"],
        "period_s": summary["period_s"],
        "config": summary["config"],
        "seq": seqs,
        "writer": writer,
        "faults": faults,
        "faults_seen_by_status": watched["faults_seen"],
        "states_seen": watched["states"],
        "rss_kb": {
            "start": rss[0],
            "end": rss[-1],
            "max": max(rss),
            "slope_kb_per_h": None if slope is None else round(slope, 1),
        },
        "writer_rss_kb": {
            "start": w_rss[0],
            "end": w_rss[-1],
            "max": max(w_rss),
            "slope_kb_per_h": None if w_slope is None else round(w_slope, 1),
        },
        "seq_wrap": wraps,
        "timing": {
            "whole_run": {
                "lateness_us": pct(cyc["lateness_us"]),
                "wake_to_command_us": pct(cyc["cycle_us"]),
            },
            "overruns": summary["overruns"],
            "skipped_cycles": summary["skipped_cycles"],
            "windows": timing_windows(cyc, summary["period_s"]),
        },
        "emulator": summary.get("emulator"),
        "exit_status": watched["exit_status"],
    }


def print_report(r: dict) -> None:
    """The verdict as lines and a table of the windows."""
    for k in (
        "ok",
        "verdict",
        "seconds",
        "seq",
        "writer",
        "faults",
        "rss_kb",
        "writer_rss_kb",
        "seq_wrap",
    ):
        print(f"{k:10} {r[k]}")
    print(
        f"{'window':>9} {'cycles':>7} {'late p50':>9} {'late p99':>9} {'late max':>9}"
        f" {'w2c p50':>8} {'w2c p99':>8} {'w2c max':>9} {'skipped':>7}"
    )
    for w in r["timing"]["windows"]:
        la, wc = w["lateness_us"], w["wake_to_command_us"]
        print(
            f"{w['window_min']:>9} {w['cycles']:7} {la['median']:9} {la['p99']:9} "
            f"{la['max']:9} {wc['median']:8} {wc['p99']:8} {wc['max']:9} "
            f"{w['skipped_deadlines']:7}"
        )


def _us(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:g}"


def print_markdown(r: dict) -> None:
    """The 5-minute windows as a markdown table (docs/benchmarks.md, "Soak")."""
    print(
        "| window (min) | cycles | skipped deadlines | lateness median / p99 / p99.9 / max (us)"
        " | wake-to-COMMAND median / p99 / p99.9 / max (us) |"
    )
    print("|---|---:|---:|---|---|")
    for w in r["timing"]["windows"]:
        la, wc = w["lateness_us"], w["wake_to_command_us"]
        row = [w["window_min"], w["cycles"], w["skipped_deadlines"]]
        row += [" / ".join(_us(d[k]) for k in ("median", "p99", "p99.9", "max")) for d in (la, wc)]
        print("| " + " | ".join(str(x) for x in row) + " |")


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--config", type=Path, default=SOAK_CONFIG)
    ap.add_argument("--keep", type=Path, help="keep the log and samples in this folder")
    ap.add_argument("--analyse", type=Path, help="only the verdict of a kept folder")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--markdown", action="store_true", help="the windows as a markdown table")
    args = ap.parse_args()
    if args.analyse:
        r = analyse(args.analyse)
    elif args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        run(args.seconds, args.config, args.keep)
        r = analyse(args.keep)
    else:
        with tempfile.TemporaryDirectory(prefix="hil-soak-") as tmp:
            run(args.seconds, args.config, Path(tmp))
            r = analyse(Path(tmp))
    if args.json:
        print(json.dumps(r, indent=1))
    elif args.markdown:
        print_markdown(r)
    else:
        print_report(r)
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
