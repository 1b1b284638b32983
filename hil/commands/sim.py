"""`hil sim [CONFIG]`: the daemon loop and the emulator in one process, lockstep, deterministic."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

from hil.config import DEFAULT_CONFIG, load_config
from hil.loop import LoopResult, bus_load, check_bus_load, describe_result, step_summaries
from hil.schema import ConfigError

HELP = "daemon loop and emulator in one process on python-can's virtual bus (lockstep)"
DESCRIPTION = """\
Run CONFIG's experiment with the daemon's control loop and the plant emulator in one
process on python-can's `virtual` interface, in lockstep: the plant advances T per SYNC and
the loop runs as fast as the code does. Deterministic: two runs of one config give equal
control fields (seq, counts, speeds, setpoints, commands, flags, plant state) bit for bit.
Logs /hil/cycle, /can/rx, /can/tx, /hil/config, /hil/events, /hil/stats and /plant/state
to one MCAP under logging.dir (log times are simulated time). Prints step metrics per
setpoint step, the saturation share, misses and the real-time factor.
Exit status: 0 when the run ends (or SIGINT/SIGTERM stops it), 1 on a FAULT or error,
2 for a bad config."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "config",
        nargs="?",
        default=str(DEFAULT_CONFIG),
        help=f"YAML experiment config (default: {DEFAULT_CONFIG.name})",
    )
    add_common_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="encoder-noise seed (default 0)")


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Options `hil sim` and `hil run` share."""
    parser.add_argument(
        "--duration", type=float, metavar="S", help="run length in s (default: duration_s)"
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--no-log", action="store_true", help="write no MCAP log")
    parser.add_argument("--log-dir", metavar="DIR", help="log folder (default: logging.dir)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")


def checked_duration(cfg, duration: float | None) -> float:
    if duration is None:
        return cfg.duration_s
    if not duration > 0:
        raise ConfigError("--duration", duration, "must be > 0 s")
    return duration


class Stopper:
    """SIGINT/SIGTERM set a flag the loop reads once per cycle (then mode 0, log closed)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        self._old: dict[int, object] = {}

    def __enter__(self) -> Stopper:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, _frame) -> None:
        self.signal = signum
        self.event.set()

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def __call__(self) -> bool:
        return self.event.is_set()


class Progress:
    """A progress line on stderr: rewritten in place on a terminal, every 10 s otherwise."""

    def __init__(self, label: str, quiet: bool):
        self.label = label
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self._last = self.t0
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if now - self._last < (1.0 if self.tty else 10.0):
            return
        self._last = now
        line = f"{self.label}: {done}/{total} cycles ({100 * done / total:.0f} %), {now - self.t0:.0f} s"
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr)
        self.shown = True

    def done(self) -> None:
        if self.shown and self.tty:
            print(file=sys.stderr)


def summary(
    cfg,
    result: LoopResult,
    *,
    config_path: str,
    log,
    wall_s: float,
    true_speed=None,
    extra: dict | None = None,
) -> dict:
    """The end-of-run summary (what --json prints)."""
    simulated = result.cycles * cfg.timing.period_s
    out = {
        "config": config_path,
        "name": cfg.name,
        **describe_result(result),
        "period_s": cfg.timing.period_s,
        "duration_s": (result.last_seq + 1) * cfg.timing.period_s,
        "wall_s": wall_s,
        "loop_wall_s": result.wall_s,
        "real_time_factor": simulated / result.wall_s if result.wall_s > 0 else None,
        "steps": step_summaries(result, cfg.setpoint.steps),
        "log": None if log is None else str(log.path),
        "log_complete": None if log is None else log.complete,
        "log_records": None if log is None else log.records_written,
        "log_dropped": None if log is None else log.dropped,
        "events": [f"{lvl}: {msg}" for lvl, msg in result.events if lvl != "info"][:20],
    }
    if true_speed is not None:
        out["steps_true_speed"] = step_summaries(result, cfg.setpoint.steps, true_speed)
    out.update(extra or {})
    return out


def finite(value):
    """NaN/inf to None, recursively: --json output is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def _fmt(x, spec: str = ".3g") -> str:
    return "-" if x is None else format(x, spec)


def print_summary(s: dict, command: str) -> None:
    p = print
    p(f"hil {command}: {s['name']} ({s['config']}): {s['state']}", end="")
    p(f" ({s['reason']})" if s["reason"] else "")
    p(
        f"  cycles {s['cycles']} ({s['duration_s']:g} s at T = {s['period_s'] * 1e3:g} ms), "
        f"ENCODER missing {s['encoder_missing']}, stale {s['stale_encoder']}, "
        f"skipped {s['skipped_cycles']} in {s['overruns']} overruns, "
        f"malformed {sum(s['malformed'].values())}"
    )
    p(f"  saturation share {100 * s['saturation_share']:.1f} %")
    for label, key in (("measured", "steps"), ("true plant", "steps_true_speed")):
        for m in s.get(key) or []:
            st = m["settling_time_s"]
            p(
                f"  step @ {m['t0_s']:g} s -> {m['setpoint']:g} rad/s ({label} speed): "
                f"overshoot {m['overshoot_pct']:.1f} %, rise {_fmt(m['rise_time_s'])} s, "
                f"settling 5 % {_fmt(st.get('5%'))} s / 2 % {_fmt(st.get('2%'))} s, "
                f"steady-state error {m['steady_state_error']:+.3g} rad/s"
            )
    t = s["timing"]
    p(
        f"  cycle cost median {_fmt(t['cycle_us']['median'], '.0f')} us, "
        f"p99 {_fmt(t['cycle_us']['p99'], '.0f')} us"
        + (
            f"; wake lateness median {_fmt(t['lateness_us']['median'], '.0f')} us, "
            f"p99 {_fmt(t['lateness_us']['p99'], '.0f')} us"
            if command == "run"
            else ""
        )
    )
    rtf = s["real_time_factor"]
    p(f"  wall {s['wall_s']:.2f} s (loop {s['loop_wall_s']:.2f} s), real-time factor {_fmt(rtf)}")
    if s["bus_load"]:
        p(
            f"  bus load {100 * s['bus_load']['nominal']:.1f} % "
            f"({100 * s['bus_load']['worst_case']:.1f} % worst-case stuffing)"
        )
    if s["log"]:
        p(
            f"  log {s['log']} ({s['log_records']} records, {s['log_dropped']} dropped"
            + ("" if s["log_complete"] else ", UNFINISHED: run `hil log recover`")
            + ")"
        )
    for e in s["events"]:
        p(f"  {e}")


def open_log(args, cfg, duration: float, role: str):
    """The run's sink (ConfigError for a full disk or a bad path) before any bus is opened."""
    from hil.mcaplog import NullSink, open_sink

    if args.no_log or not cfg.logging.enabled:
        return NullSink()
    return open_sink(
        args.log_dir,
        cfg.logging,
        run_name=cfg.name,
        duration_s=duration,
        period_s=cfg.timing.period_s,
        metadata={"role": role, "config": str(args.config), "argv": " ".join(sys.argv)},
    )


def run(args: argparse.Namespace) -> int:
    from drivers.protocol import Protocol
    from hil.mcaplog import CONFIG, config_record
    from hil.sim import check_sim_config, run_sim

    wall0 = time.perf_counter()
    cfg = load_config(args.config)
    duration = checked_duration(cfg, args.duration)
    check_sim_config(cfg)
    check_bus_load(
        bus_load(Protocol(cfg.bus.node_id, cfg.bus.id_base), cfg.timing.period_s, cfg.bus.bitrate),
        cfg.bus.max_bus_load,
    )
    sink = open_log(args, cfg, duration, "hil sim")
    progress = Progress(f"hil sim {Path(args.config).name}", args.quiet or args.json)
    log = None
    try:
        sink.put(CONFIG, config_record(cfg, source=str(args.config)), 0)
        with Stopper() as stop:
            sim = run_sim(
                cfg,
                sink,
                duration_s=duration,
                should_stop=stop,
                on_progress=progress,
                seed=args.seed,
            )
    finally:
        progress.done()
        res = sink.close()
        log = res if res.path is not None else None
    s = summary(
        cfg,
        sim.result,
        config_path=str(args.config),
        log=log,
        wall_s=time.perf_counter() - wall0,
        true_speed=sim.true_speed,
        extra={"emulator": sim.emulator_counters, "seed": args.seed},
    )
    if args.json:
        print(json.dumps(finite(s), indent=1, default=str, allow_nan=False))
    else:
        print_summary(s, "sim")
    return 0 if sim.result.state in ("finished", "stopped") else 1
