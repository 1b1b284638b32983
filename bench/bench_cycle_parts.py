"""The cost of one ``hil sim`` cycle, part by part, before (main) and after (this tree).

On the three-inertia config (configs/ma_hori_stable.yaml) with full logging (every frame,
the plant state), a worker process:

1. runs the sim once recording each part's real inputs: the frames of each cycle, the
   plant's ``advance`` calls, the controller's and the supervisor's calls (with the rig's
   reports between them), the arguments of the cycle record and the sink hand-offs;
2. times each part's real functions on those inputs, one sample per cycle, in cycle order:
   transport (the frames through the in-process channel and the daemon's ``RigBus``),
   codec (each frame encoded by ``Protocol.message`` and decoded by its receiver's
   ``FrameDecoder``), plant (``advance`` calls and ``encoder_count``), controller
   (``Controller.step``), supervisor (``Supervisor.step`` less the controller call inside),
   record build (the cycle record, the frame records, ``plant.state()``) and hand-off (the
   recorded ``put_many_wait``/``put_wait`` calls into a real MCAP ``ProcessSink``);
3. times whole cycles (``ControlLoop._cycle``, which includes the emulator answering inside
   ``send``) of a run with a sink that discards (the work up to the sink, records built)
   and of a run with the real MCAP sink.

``loop rest`` is the whole cycle (to the sink) less the measured parts: the loop's body,
the rig link, the emulator's protocol logic and the in-process rig's plumbing.

The parent runs the worker on a pristine copy of ``main`` (``git archive main``) and on
this tree, alternately, and prints the medians side by side with the budget of issue 12
and the ratio of medians. ``python bench/bench_cycle_parts.py [--rounds N] [--sim-s S]``.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = "ma_hori_stable"
SIM_S = 1.0
ROUNDS = 4

#: issue 12's budget per part (us); None: no budget of its own
BUDGET_US = {
    "transport": 2.0,
    "codec": 3.0,
    "plant": 5.0,
    "controller": 1.5,
    "supervisor": None,
    "record build": 4.0,
    "loop rest": None,
    "loop rest + supervisor": 4.5,
    "whole cycle, to the sink": 20.0,  # the sum of the part budgets above
    "hand-off (MCAP sink)": None,
    "whole cycle, MCAP sink": 20.0,
}
PARTS = tuple(BUDGET_US)


# ---- the worker (runs with the tree under test first on sys.path) -------------------------


def _median(samples) -> float:
    import numpy as np

    return float(np.median(np.asarray(samples, dtype=float))) / 1e3 if len(samples) else 0.0


class _Recorder:
    """What one recording run saw, by cycle."""

    def __init__(self) -> None:
        self.n = -1
        self.frames: dict[int, list] = defaultdict(list)  # (msg copy, "tx" | "rx")
        self.advance: dict[int, list] = defaultdict(list)  # (dt, u)
        self.supervisor: list = []  # ("step" | "rig_heartbeat" | "rig_emcy", args, kwargs)
        self.controller: list = []  # (args, kwargs)
        self.cycle_record: dict[int, tuple] = {}
        self.handoffs: dict[int, list] = defaultdict(list)  # ("many" | "one", args)
        self.loop = None

    # ---- the wrappers of the recording run (each takes the real function) ----

    def cycle(self, f):
        def w(loop, t0, n, skipped):
            self.n, self.loop = n, loop
            return f(loop, t0, n, skipped)

        return w

    def send(self, f):
        def w(bus, msg, timeout=None):
            self.frames[self.n].append((copy.copy(msg), ""))  # the direction: set by id
            return f(bus, msg, timeout)

        return w

    def calls(self, kind):
        def make(f):
            def w(sup, *a, **k):
                self.supervisor.append((kind, a, k))
                return f(sup, *a, **k)

            return w

        return make

    def ctrl(self, f):
        def w(ctrl, *a, **k):
            self.controller.append((a, k))
            return f(ctrl, *a, **k)

        return w

    def record_args(self, f):
        def w(loop, n, t_s, reference, sp, step, skipped, timing):
            self.cycle_record[n] = (n, t_s, reference, sp, copy.copy(step), skipped, timing)
            return f(loop, n, t_s, reference, sp, step, skipped, timing)

        return w

    def plant_factory(self, f):
        def w(*a, **k):
            plant = f(*a, **k)
            adv = plant.advance

            def advance(dt, u):
                self.advance[self.n].append((dt, u))
                return adv(dt, u)

            plant.advance = advance
            return plant

        return w


def _discard_sink(rec: _Recorder | None):
    from hil.mcapio.sink import Sink

    class Discard(Sink):
        """Takes every record (frames too) and drops it; records the calls if asked."""

        logs_frames = True

        def put(self, topic, record, log_time_ns=None):
            if rec is not None:
                rec.handoffs[rec.n].append(("one", (topic, record, log_time_ns)))
            return True

        def put_wait(self, topic, record, log_time_ns=None, timeout_s=None):
            return self.put(topic, record, log_time_ns)

        def put_many(self, items):
            if rec is not None:
                rec.handoffs[rec.n].append(("many", (list(items),)))
            return True

        def put_many_wait(self, items, timeout_s=None):
            return self.put_many(items)

        @property
        def dropped(self):
            return 0

        def close(self):
            return None

    return Discard()


def _record(cfg, sim_s: float) -> _Recorder:
    """One run with every part's inputs recorded (wrappers: not a timing run)."""
    import hil.daemon.inprocess_rig as ir
    from drivers.inprocess import InProcessBus
    from hil.control.base import Controller
    from hil.daemon.cycle import Supervisor
    from hil.daemon.loop import ControlLoop

    rec = _Recorder()
    saved = []
    for owner, name, make in (
        (ControlLoop, "_cycle", rec.cycle),
        (ControlLoop, "_cycle_record", rec.record_args),
        (InProcessBus, "send", rec.send),
        (Supervisor, "step", rec.calls("step")),
        (Supervisor, "rig_heartbeat", rec.calls("rig_heartbeat")),
        (Supervisor, "rig_emcy", rec.calls("rig_emcy")),
        (Controller, "step", rec.ctrl),
        (ir, "make_plant", rec.plant_factory),
    ):
        saved.append((owner, name, getattr(owner, name)))
        setattr(owner, name, make(getattr(owner, name)))
    try:
        ir.run_sim(cfg, _discard_sink(rec), duration_s=sim_s)
    finally:
        for owner, name, f in reversed(saved):
            setattr(owner, name, f)
    rx_ids = _daemon_rx_ids(cfg)
    for frames in rec.frames.values():  # the rig's frames are what the daemon receives
        for i, (msg, _) in enumerate(frames):
            frames[i] = (msg, "rx" if msg.arbitration_id in rx_ids else "tx")
    return rec


#: record fields that are the machine's (wall clock, timing), not the simulation's
_NOT_SIMULATED = {"compute_us", "cycle_us", "timestamp_s", "channel"}


def _digest(rec: _Recorder) -> str:
    """SHA-256 of every /hil/cycle, /can/*, /plant/state record (and log time) handed off,
    per topic in order, floats by repr: equal before and after iff the outputs are."""
    import hashlib

    from hil.mcapio.topics import CAN_RX, CAN_TX, CYCLE, PLANT_STATE

    topics = (CYCLE, CAN_RX, CAN_TX, PLANT_STATE)
    by_topic: dict[str, list] = {t: [] for t in topics}
    for n in sorted(rec.handoffs):
        for kind, args in rec.handoffs[n]:
            for topic, record, t in args[0] if kind == "many" else [args]:
                if topic in by_topic:
                    kept = {k: v for k, v in record.items() if k not in _NOT_SIMULATED}
                    by_topic[topic].append((t, kept))
    return hashlib.sha256(repr([by_topic[t] for t in topics]).encode()).hexdigest()


def _daemon_rx_ids(cfg) -> set[int]:
    from drivers.protocol import DAEMON_RX, Protocol

    proto = Protocol(cfg.bus.node_id, cfg.bus.id_base)
    return {proto.ids[n] for n in DAEMON_RX}


def _time_transport(cfg, rec: _Recorder) -> list[int]:
    from drivers.bus import RigBus
    from drivers.inprocess import in_process_pair
    from drivers.protocol import DAEMON_RX, Protocol

    proto = Protocol(cfg.bus.node_id, cfg.bus.id_base)
    daemon_raw, rig_raw = in_process_pair("hil-sim-bench")
    daemon = RigBus(daemon_raw, can_filters=proto.filters(DAEMON_RX))
    pc = time.perf_counter_ns
    out = []
    for n in sorted(rec.frames):
        frames = rec.frames[n]
        t0 = pc()
        for msg, direction in frames:
            if direction == "tx":
                daemon.send(msg)
                rig_raw.recv(0.0)
            else:
                rig_raw.send(msg)
                daemon.recv(0.0)
        out.append(pc() - t0)
    daemon_raw.shutdown()
    rig_raw.shutdown()
    return out


def _time_codec(cfg, rec: _Recorder) -> list[int]:
    from drivers.protocol import DAEMON_RX, RIG_RX, FrameDecoder, Protocol

    proto = Protocol(cfg.bus.node_id, cfg.bus.id_base)
    names = {c.frame_id: n for n, c in proto.codecs.items()}
    daemon_dec, rig_dec = FrameDecoder(proto, DAEMON_RX), FrameDecoder(proto, RIG_RX)
    cycles = []
    for n in sorted(rec.frames):  # the values each frame was encoded from
        row = []
        for msg, direction in rec.frames[n]:
            name = names[msg.arbitration_id]
            values = proto.codecs[name].decode(bytes(msg.data))
            row.append((name, values, daemon_dec if direction == "rx" else rig_dec))
        cycles.append(row)
    pc = time.perf_counter_ns
    message = proto.message
    out = []
    for row in cycles:
        t0 = pc()
        for name, values, dec in row:
            dec.decode(message(name, values))
        out.append(pc() - t0)
    return out


def _time_plant(cfg, rec: _Recorder) -> tuple[list[int], list[int]]:
    """(advance + encoder_count, state()) per cycle, replayed on a fresh plant."""
    from plant_emulator.models import make_plant

    plant = make_plant(cfg.rig, cfg.encoder, seed=0)
    pc = time.perf_counter_ns
    adv, state = [], []
    for n in sorted(rec.advance):
        calls = rec.advance[n]
        t0 = pc()
        for dt, u in calls:
            plant.advance(dt, u)
        plant.encoder_count()
        t1 = pc()
        plant.state()
        t2 = pc()
        adv.append(t1 - t0)
        state.append(t2 - t1)
    return adv, state


def _time_controller(cfg, rec: _Recorder) -> list[int]:
    from hil.daemon.controller_builder import build_controller

    ctrl = build_controller(cfg)
    pc = time.perf_counter_ns
    ctrl.reset()  # as the supervisor does when running begins
    out = []
    for a, k in rec.controller:
        t0 = pc()
        ctrl.step(*a, **k)
        out.append(pc() - t0)
    return out


def _time_supervisor(cfg, rec: _Recorder) -> list[int]:
    """``Supervisor.step`` less the controller's step inside it, per cycle."""
    from hil.daemon.controller_builder import build_controller
    from hil.daemon.cycle import Supervisor

    inner = [0]
    pc = time.perf_counter_ns

    class Timed:
        """The controller, its ``step`` timed (the supervisor's own time is the rest)."""

        def __init__(self, ctrl):
            self._ctrl = ctrl

        def step(self, *a, **k):
            t = pc()
            r = self._ctrl.step(*a, **k)
            inner[0] += pc() - t
            return r

        def __getattr__(self, name):
            return getattr(self._ctrl, name)

    ctrl = Timed(build_controller(cfg))
    sup = Supervisor.from_config(cfg, ctrl, armed=True)
    out = []
    for kind, a, k in rec.supervisor:
        if kind != "step":
            getattr(sup, kind)(*a, **k)
            continue
        inner[0] = 0
        t0 = pc()
        sup.step(*a, **k)
        out.append(pc() - t0 - inner[0])
    return out


def _time_records(rec: _Recorder, state_ns: list[int]) -> list[int]:
    loop = rec.loop
    pc = time.perf_counter_ns
    out = []
    for i, n in enumerate(sorted(rec.cycle_record)):
        args = rec.cycle_record[n]
        frames = rec.frames.get(n, ())
        loop._log_time = args[6][0]
        t0 = pc()
        for msg, direction in frames:
            loop._log_frame(msg, direction)
        loop._cycle_record(*args)
        out.append(pc() - t0 + (state_ns[i] if i < len(state_ns) else 0))
        loop._batch.clear()
    return out


def _time_handoff(cfg, rec: _Recorder, log_dir: str) -> list[int]:
    from hil.mcapio import open_sink

    sink = open_sink(log_dir, cfg.logging, run_name="bench-parts")
    pc = time.perf_counter_ns
    out = []
    try:
        for n in sorted(rec.handoffs):
            if n < 0:
                continue
            calls = rec.handoffs[n]
            t0 = pc()
            for kind, args in calls:
                if kind == "many":
                    sink.put_many_wait(args[0], 1.0)
                else:
                    sink.put_wait(*args, 1.0)
            out.append(pc() - t0)
    finally:
        sink.close()
    return out


def _whole(cfg, sim_s: float, sink) -> tuple[list[int], float]:
    """``ControlLoop._cycle`` per call, and the real-time factor of the run."""
    import hil.daemon.inprocess_rig as ir
    from hil.daemon.loop import ControlLoop

    real = ControlLoop._cycle
    pc = time.perf_counter_ns
    out: list[int] = []

    def timed(self, t0, n, skipped):
        t = pc()
        real(self, t0, n, skipped)
        out.append(pc() - t)

    ControlLoop._cycle = timed
    try:
        res = ir.run_sim(cfg, sink, duration_s=sim_s).result
    finally:
        ControlLoop._cycle = real
    return out, res.cycles * cfg.timing.period_s / res.wall_s


def worker(sim_s: float) -> dict:
    """Every part's median (us) on this interpreter's tree."""
    import hil
    from hil.config import load_config
    from hil.mcapio import open_sink

    tree = Path(os.environ.get("HIL_BENCH_TREE", ROOT))
    cfg = load_config(tree / "configs" / f"{CONFIG}.yaml")
    _whole(cfg, 0.2, _discard_sink(None))  # warm-up: imports, caches
    rec = _record(cfg, sim_s)
    adv, state = _time_plant(cfg, rec)
    parts = {
        "transport": _median(_time_transport(cfg, rec)),
        "codec": _median(_time_codec(cfg, rec)),
        "plant": _median(adv),
        "controller": _median(_time_controller(cfg, rec)),
        "supervisor": _median(_time_supervisor(cfg, rec)),
        "record build": _median(_time_records(rec, state)),
    }
    with tempfile.TemporaryDirectory() as tmp:
        parts["hand-off (MCAP sink)"] = _median(_time_handoff(cfg, rec, tmp))
        whole, rtf_discard = _whole(cfg, sim_s, _discard_sink(None))
        sink = open_sink(tmp, cfg.logging, run_name="bench-parts-whole")
        try:
            whole_mcap, rtf_mcap = _whole(cfg, sim_s, sink)
        finally:
            sink.close()
    parts["whole cycle, to the sink"] = _median(whole)
    parts["whole cycle, MCAP sink"] = _median(whole_mcap)
    measured = ("transport", "codec", "plant", "controller", "supervisor", "record build")
    rest = parts["whole cycle, to the sink"] - sum(parts[k] for k in measured)
    parts["loop rest"] = rest
    parts["loop rest + supervisor"] = rest + parts["supervisor"]
    return {
        "tree": str(Path(hil.__file__).resolve().parent.parent),
        "outputs_sha256": _digest(rec),
        "cycles": len(whole),
        "parts_us": parts,
        "real_time_factor_discard": rtf_discard,
        "real_time_factor_mcap": rtf_mcap,
    }


# ---- the parent: base and case alternated ---------------------------------------------------


def _base_tree(dest: Path, ref: str = "main") -> Path:
    """A pristine copy of ``ref`` (git archive: no worktree, no branch touched)."""
    tar = dest / "base.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(tar), ref], check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(dest / "tree", filter="data")
    return dest / "tree"


def _run_worker(tree: Path, arg: float, bench_file: Path | None = None) -> dict:
    """``worker(arg)`` of ``bench_file`` (this file) in a process importing ``tree``'s code."""
    env = dict(os.environ, PYTHONPATH=str(tree), HIL_BENCH_TREE=str(tree))
    bench_file = bench_file or Path(__file__).resolve()
    cmd = [sys.executable, "-c", _WORKER_SNIPPET, str(bench_file), str(arg)]
    done = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"worker on {tree} failed:\n{done.stderr[-3000:]}")
    got = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(got["tree"]) != tree.resolve():
        raise RuntimeError(f"worker imported hil from {got['tree']}, not {tree}")
    return got


#: the worker runs this bench file's code against the tree first on sys.path
_WORKER_SNIPPET = """
import importlib.util, json, sys
spec = importlib.util.spec_from_file_location("bench_worker", sys.argv[1])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
print(json.dumps(mod.worker(float(sys.argv[2]))))
"""


def _load() -> str:
    try:
        return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "load average unknown"


def _table(before: dict[str, float], after: dict[str, float]) -> str:
    head = f"{'part (median per cycle, us)':<30} {'before':>9} {'after':>9} {'budget':>8}  ratio"
    lines = [head, "-" * len(head)]
    for part in PARTS:
        b, a, budget = before[part], after[part], BUDGET_US[part]
        ratio = a / b if b else float("nan")
        bud = f"{budget:8.1f}" if budget is not None else f"{'-':>8}"
        lines.append(f"{part:<30} {b:9.2f} {a:9.2f} {bud}  {ratio:5.2f}")
    return "\n".join(lines)


def _pooled(runs: list[dict]) -> dict[str, float]:
    import numpy as np

    return {p: float(np.median([r["parts_us"][p] for r in runs])) for p in PARTS}


def main(argv: list[str] | None = None) -> None:
    from bench.harness import format_machine

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    ap.add_argument("--sim-s", type=float, default=SIM_S)
    ap.add_argument("--base", default="main", help="git ref of the baseline (default main)")
    args = ap.parse_args(argv if argv is not None else [])
    load0 = _load()
    before, after = [], []
    with tempfile.TemporaryDirectory() as tmp:
        base = _base_tree(Path(tmp), args.base)
        for _ in range(args.rounds):
            before.append(_run_worker(base, args.sim_s))
            after.append(_run_worker(ROOT, args.sim_s))
    b, a = _pooled(before), _pooled(after)
    print(f"== cycle parts: hil sim {CONFIG}, full logging ==")
    print(format_machine())
    print(f"{load0} at the start, {_load()} at the end")
    print(
        f"before: {args.base} (git archive), after: {ROOT}; {args.rounds} rounds alternated, "
        f"{before[0]['cycles']} cycles each; figures: median of the rounds' medians"
    )
    print(_table(b, a))
    digests = {r["outputs_sha256"] for r in before + after}
    print(
        "outputs (every cycle, frame and plant-state field but the timing ones, log times): "
        + ("bit-identical before and after" if len(digests) == 1 else f"DIFFER: {digests}")
    )
    rtf = {
        k: (
            float(sorted(r[k] for r in before)[len(before) // 2]),
            float(sorted(r[k] for r in after)[len(after) // 2]),
        )
        for k in ("real_time_factor_discard", "real_time_factor_mcap")
    }
    for k, (x, y) in rtf.items():
        print(f"{k}: before {x:.1f}x, after {y:.1f}x")
    print(
        "(loop rest = whole cycle to the sink - the measured parts: loop body, rig link, "
        "emulator logic, in-process rig; ratio = after / before)"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
