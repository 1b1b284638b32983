"""What the commands share: exit statuses, bus and run options, signals, progress, summaries.

Kept light to import (``hil --help`` imports it): heavy modules are imported where used.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time

from hil.schema import ConfigError

EXIT_CONFIG = 2
EXIT_NOT_AVAILABLE = 3


@contextlib.contextmanager
def writing_to(option: str, path: object):
    """Around the writes to a path the user named: an OSError there (a folder, a file in the
    path, no permission, a read-only mount, a name too long) is a config error naming the
    option (status 2), not an internal error (status 1; issue 13)."""
    try:
        yield
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ConfigError(option, str(path), f"cannot be written: {why}") from None


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The python-can bus options, as the rig package defines them (one definition)."""
    from drivers.bus import add_bus_arguments as add

    add(parser)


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
    """``--duration`` or the config's ``duration_s``, bounded as ``duration_s`` is."""
    from hil.config import MAX_DURATION_S, check_cycles

    if duration is None:
        return cfg.duration_s
    if not 0 < duration <= MAX_DURATION_S:  # also NaN and inf
        raise ConfigError("--duration", duration, f"must be > 0 s and <= {MAX_DURATION_S} s")
    check_cycles(duration, cfg.timing.period_s, "--duration")
    return duration


class Stopper:
    """SIGINT/SIGTERM set a flag the loop reads once per cycle (then mode 0, log closed)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        self.count = 0  #: signals received: the first stops with the ramp, a second at once
        self._old: dict[int, object] = {}

    def __enter__(self) -> Stopper:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, _frame) -> None:
        self.signal = signum
        self.count += 1
        self.event.set()

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def __call__(self) -> int:
        return max(self.count, 1) if self.event.is_set() else 0


class Progress:
    """A progress line on stderr: rewritten in place on a terminal, every 10 s otherwise."""

    def __init__(self, label: str, quiet: bool):
        self.label = label
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self._last = self.t0
        self.shown = False

    def __call__(self, done: int, total: int | None, state: str = "") -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if now - self._last < (1.0 if self.tty else 10.0):
            return
        self._last = now
        of = f"/{total} cycles ({100 * done / total:.0f} %)" if total else " cycles"
        line = f"{self.label}: {done}{of}, {now - self.t0:.0f} s" + (f", {state}" if state else "")
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr)
        self.shown = True

    def done(self) -> None:
        if self.shown and self.tty:
            print(file=sys.stderr)


def summary(
    cfg,
    result,
    *,
    config_path: str,
    log,
    wall_s: float,
    true_speed=None,
    extra: dict | None = None,
) -> dict:
    """The end-of-run summary of a :class:`~hil.daemon.result.LoopResult` (what --json prints)."""
    from hil.daemon.result import describe_result
    from hil.metrics import step_summaries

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
        "steps": step_summaries(result.t_s, result.speed, result.saturated, cfg.setpoint.steps),
        "log": None if log is None else str(log.path),
        "log_complete": None if log is None else log.complete,
        "log_records": None if log is None else log.records_written,
        "log_dropped": None if log is None else log.dropped,
        "log_error": None if log is None else (log.error or None),
        "log_parts": None if log is None else [str(p) for p in getattr(log, "parts", [])],
        "events": [f"{lvl}: {msg}" for lvl, msg in result.events if lvl != "info"][:20],
    }
    if true_speed is not None:
        out["steps_true_speed"] = step_summaries(
            result.t_s, true_speed, result.saturated, cfg.setpoint.steps
        )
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
        parts = s.get("log_parts") or []
        p(
            f"  log {s['log']} ({s['log_records']} records, {s['log_dropped']} dropped"
            + (f"; {len(parts)} parts, the last {parts[-1]}" if len(parts) > 1 else "")
            + ")"
            + (
                ""
                if s["log_complete"]
                else f"\n  log INCOMPLETE: {s.get('log_error') or 'unfinished'}; "
                "the run fails (status 1); `hil log recover` the file"
            )
            + (
                f"\n  log MISSING {s['log_dropped']} records (dropped: the writer fell "
                "behind); the run fails (status 1)"
                if s["log_complete"] and s["log_dropped"]
                else ""
            )
        )
    for e in s["events"]:
        p(f"  {e}")


def emit_summary(s: dict, command: str, *, as_json: bool) -> None:
    """The summary on stdout: strict JSON for scripts, or the lines for a person."""
    if as_json:
        import json

        print(json.dumps(finite(s), indent=1, default=str, allow_nan=False))
    else:
        print_summary(s, command)


def open_log(
    args, cfg, duration: float, role: str, *, live: dict | None = None, time_base: str = "wall"
):
    """The run's sink (ConfigError for a full disk or a bad path) before any bus is opened;
    ``live``: its writer also serves the live view (hil.mcapio.live.live_options);
    ``time_base`` (hil.mcapio.meta: "simulated" or "wall") goes in its metadata."""
    from hil.mcapio import NullSink, open_sink

    if args.no_log or not cfg.logging.enabled:
        return NullSink()
    return open_sink(
        args.log_dir,
        cfg.logging,
        run_name=cfg.name,
        duration_s=duration,
        period_s=cfg.timing.period_s,
        metadata={
            "role": role,
            "config": str(args.config),
            "argv": " ".join(sys.argv),
            "time_base": time_base,
        },
        live=live,
    )


def add_operation_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of a daemon an operator runs: arming, dry run, the control socket."""
    parser.add_argument(
        "--arm",
        action="store_true",
        help="arm at start: run (clearing a latched rig fault first) once the rig is ready",
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="run the whole loop and log the commands it would send, but send mode 0",
    )
    parser.add_argument(
        "--ctl-socket",
        nargs="?",
        const="",
        metavar="PATH",
        help="serve `hil ctl` on a Unix socket (no PATH: the default one, see `hil ctl --help`); "
        "the daemon then stays up in stopped and fault until `hil ctl shutdown` or SIGTERM, "
        "and --duration is its lifetime (default: unlimited)",
    )
    parser.add_argument(
        "--instance",
        metavar="NAME",
        help="instance name (several rigs on one PC): names the default socket",
    )


def ctl_socket_path(args, cfg) -> str | None:
    """The control socket asked for: --ctl-socket [PATH], else operation.ctl_socket."""
    want = getattr(args, "ctl_socket", None)
    if want is None:
        want = cfg.operation.ctl_socket
    if want is None:
        return None
    if want:
        return want
    from hil.daemon.ctl import default_socket_path

    return str(default_socket_path(getattr(args, "instance", None)))


def daemon_duration(args, cfg, socket_path: str | None) -> float:
    """The run's length: with a control socket, --duration or unlimited (math.inf)."""
    if socket_path is not None and args.duration is None:
        return math.inf
    return checked_duration(cfg, args.duration)


@contextlib.contextmanager
def control_socket(loop, path: str | None, group: str | None):
    """Serve ``hil ctl`` for ``loop`` on ``path`` (nothing when None) while the block runs."""
    if path is None:
        yield None
        return
    from hil.daemon.ctl import CtlServer
    from hil.daemon.operator import make_handler

    desk = loop.desk
    server = CtlServer(path, make_handler(loop, desk), group=group, on_event=desk.note)
    server.start()
    loop.event("info", f"control socket {path}")
    try:
        yield server
    finally:
        server.close()
