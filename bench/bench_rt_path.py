"""The real-time path's own cost: wake to COMMAND handed to the bus, at 1 kHz, before/after.

``hil run``'s code path (:class:`~hil.daemon.loop.ControlLoop` on CLOCK_MONOTONIC,
sleep-then-spin to absolute deadlines, the rig link, the supervisor, the codec, the frame
records, the MCAP sink's non-blocking hand-off) with the in-process rig of
:mod:`hil.daemon.inprocess_rig` standing in for the bus (``hil sim --wall-clock``). The
loop's ``cycle_us`` runs from the wake to the COMMAND handed to the bus; the emulator
answers inside ``send`` here (on a rig it is another node), so its time inside the window
(``InProcessRig._pump`` between the wake and the COMMAND) is measured per cycle and taken
out. The two timing wrappers' own cost (about 0.5 us a cycle) stays in: the figure is an
upper bound of the path's cost.

The config is the shipped one with the missed-cycle FAULT and the rig's watchdogs moved
far out (a loaded host overruns; a run that faults measures nothing); a run that still
ends early is followed by another until the cycles are collected.

The parent runs the worker on a pristine copy of ``main`` and on this tree, alternately
(``--rounds`` rounds of ``--seconds`` s each: 1 000 cycles a second), and prints p50 / p99 /
max of both with the load average. Target (issue 12): p99 <= 50 us on a quiet core.
``python -m bench.bench_rt_path [--rounds N] [--seconds S]``
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = "ma_hori_stable"
ROUNDS = 2
SECONDS = 5.0
TARGET_P99_US = 50.0


def worker(seconds: float) -> dict:
    """Per-cycle wake-to-COMMAND time less the in-window emulator time, and the lateness."""
    import numpy as np

    import hil
    import hil.daemon.inprocess_rig as ir
    from hil.config import load_config
    from hil.daemon.loop import ControlLoop
    from hil.daemon.rig import HilRigLink
    from hil.mcapio import open_sink

    tree = Path(os.environ.get("HIL_BENCH_TREE", ROOT))
    cfg = _tolerant(load_config(tree / "configs" / f"{CONFIG}.yaml"))
    pc = time.perf_counter_ns
    window = [False]
    rig_ns: list[int] = []
    real_cycle, real_command, real_pump = (
        ControlLoop._cycle,
        HilRigLink.command,
        ir.InProcessRig._pump,
    )

    def cycle(self, t0, n, skipped):
        rig_ns.append(0)
        window[0] = True
        return real_cycle(self, t0, n, skipped)

    def command(self, n, cmd):
        real_command(self, n, cmd)
        window[0] = False  # the COMMAND is handed over: the loop's c1 follows

    def pump(self):
        if not window[0]:
            return real_pump(self)
        t = pc()
        real_pump(self)
        rig_ns[-1] += pc() - t
        return None

    ControlLoop._cycle, HilRigLink.command, ir.InProcessRig._pump = cycle, command, pump
    own, late, rigs, ends, overruns, skipped = [], [], [], [], 0, 0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            while len(own) < seconds / cfg.timing.period_s:  # a run that faults: another one
                rig_ns.clear()
                sink = open_sink(tmp, cfg.logging, run_name="bench-rt")
                try:
                    res = ir.run_sim(cfg, sink, duration_s=seconds, wall_clock=True).result
                finally:
                    sink.close()
                cycle_us = np.frombuffer(res.cycle_us, dtype=np.float64)
                rig_us = np.asarray(rig_ns[: len(cycle_us)], dtype=float) / 1e3
                own += (cycle_us - rig_us).tolist()
                rigs += rig_us.tolist()
                late += np.frombuffer(res.lateness_us, dtype=np.float64).tolist()
                ends.append(f"{res.state} {res.reason}".strip())
                overruns += res.overruns
                skipped += res.skipped_cycles
    finally:
        ControlLoop._cycle, HilRigLink.command, ir.InProcessRig._pump = (
            real_cycle,
            real_command,
            real_pump,
        )
    return {
        "tree": str(Path(hil.__file__).resolve().parent.parent),
        "own_us": own,
        "rig_us_median": float(np.median(rigs)),
        "lateness_us": late,
        "overruns": overruns,
        "skipped": skipped,
        "ends": ends,
    }


def _tolerant(cfg):
    """``cfg`` with the missed-cycle FAULT and the rig's watchdogs far out: on a loaded
    host the loop overruns, and a run that faults after 10 cycles measures nothing."""
    from hil.config import config_to_dict, parse_config

    d = config_to_dict(cfg)
    d["timing"]["max_missed_cycles"] = 100_000
    d["rig"]["watchdog_s"] = d["rig"]["sync_timeout_s"] = 60.0
    d["operation"]["rig_heartbeat_timeout_s"] = None
    return parse_config(d)


def _pcts(samples) -> str:
    import numpy as np

    a = np.asarray(samples, dtype=float)
    p50, p99 = np.percentile(a, (50, 99))
    return f"{a.size:>7} {p50:9.2f} {p99:9.2f} {a.max():10.1f}"


def main(argv: list[str] | None = None) -> None:
    # here, not at the top: the worker runs this file against a tree without these helpers
    from bench.bench_cycle_parts import _base_tree, _load, _run_worker
    from bench.harness import format_machine

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    ap.add_argument("--seconds", type=float, default=SECONDS)
    ap.add_argument("--base", default="main", help="git ref of the baseline (default main)")
    args = ap.parse_args(argv if argv is not None else [])
    load0 = _load()
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    here = Path(__file__).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        base = _base_tree(Path(tmp), args.base)
        for _ in range(args.rounds):
            runs["before"].append(_run_worker(base, args.seconds, here))
            runs["after"].append(_run_worker(ROOT, args.seconds, here))
    print("== real-time path: wake to COMMAND handed to the bus (hil run's loop, 1 kHz) ==")
    print(format_machine())
    print(f"{load0} at the start, {_load()} at the end (2 cores shared: not a quiet core)")
    head = f"{'':<40} {'cycles':>7} {'p50 us':>9} {'p99 us':>9} {'max us':>10}"
    print(head)
    print("-" * len(head))
    for label, key in (
        ("wake to COMMAND, less the emulator", "own_us"),
        ("wake lateness", "lateness_us"),
    ):
        for which in ("before", "after"):
            samples = [x for r in runs[which] for x in r[key]]
            print(f"{label + ', ' + which:<40} {_pcts(samples)}")
    for which in ("before", "after"):
        rs = runs[which]
        print(
            f"{which}: emulator inside the window, median {rs[0]['rig_us_median']:.1f} us "
            f"(taken out); overruns {sum(r['overruns'] for r in rs)}, "
            f"skipped {sum(r['skipped'] for r in rs)}; runs ended: "
            f"{sorted({e for r in rs for e in r['ends']})}"
        )
    print(f"target: p99 <= {TARGET_P99_US:g} us on a quiet core")


if __name__ == "__main__":
    main(sys.argv[1:])
