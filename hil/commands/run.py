"""`hil run CONFIG [bus args]`: the control loop against a rig (or `hil emulate`) on a real bus."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.commands.common import (
    Progress,
    Stopper,
    add_bus_arguments,
    add_common_arguments,
    add_operation_arguments,
    control_socket,
    ctl_socket_path,
    daemon_duration,
    emit_summary,
    open_log,
    summary,
)
from hil.config import load_config
from hil.daemon.bootcount import check_instance
from hil.daemon.rig_lock import RigLock, rig_lock_key_of_bus
from hil.mcapio.live import add_live_arguments, announcement, live_options
from hil.schema import ConfigError

HELP = "run the control daemon against a rig on a CAN bus (rig PC / vcan)"
DESCRIPTION = """\
Run CONFIG's experiment against the rig on a CAN bus: SYNC at each absolute deadline on
CLOCK_MONOTONIC, wait timing.encoder_timeout_s for ENCODER, controller, COMMAND; every cycle,
frame, event and 1 Hz timing statistics go to one MCAP under logging.dir.
Nothing enables the drive but arming, an operator's act: --arm (at start, once the rig is
ready), or `hil ctl arm` with --ctl-socket; a latched rig fault is cleared with the
fault-reset edge only on arming. --dry-run runs the whole loop armed but sends mode 0 (the
commands it would send are logged). A stop (end of the run, SIGINT, SIGTERM, `hil ctl stop`)
ramps the speed setpoint to zero at operation.stop_ramp_rad_s2, then sends mode 0; a second
signal or a FAULT sends mode 0 at once. With --ctl-socket the daemon stays up in stopped and
fault until `hil ctl shutdown` or SIGTERM, and --duration is its lifetime (default unlimited).
One daemon per rig (a lock on the bus and node); a persisted boot counter goes out in
DAEMON_HEARTBEAT; under systemd it sends READY, STATUS and WATCHDOG (deploy/, docs/rig-pc.md).
timing.realtime (SCHED_FIFO, affinity, mlockall, timer slack, GIL switch interval) is applied
where allowed; what fails is a warning.
--lockstep runs against `hil emulate --lockstep` as fast as it answers (simulated clock, no
deadlines; a rig silent for timing.lockstep_abort_s of wall time is a FAULT).
The bus comes from the config's bus section, overridden by -i/-c/-b, with python-can's config
file and CAN_* environment filling in the rest.
Exit status: 0 when the run ends (or SIGINT/SIGTERM/`hil ctl shutdown` stops it) with its log
complete, 1 on a FAULT (with a control socket: a run that ends still in FAULT), a lost bus,
an error or an incomplete log (records dropped included),
2 for a bad config, nothing to arm the run, a plan above bus.max_bus_load, a bus that cannot
be opened or a rig held by another daemon."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="YAML experiment config")
    add_bus_arguments(parser)
    add_common_arguments(parser)
    add_operation_arguments(parser)
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="simulated clock: next cycle as soon as the last is done (rig: hil emulate --lockstep)",
    )
    add_live_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from drivers.bus import BusOpenError, bitrate_in_effect, open_bus_from
    from drivers.protocol import Protocol
    from hil.daemon.busload import checked_bus_load, checked_requested_bitrate
    from hil.mcapio.meta import time_base

    wall0 = time.perf_counter()
    cfg = load_config(args.config)
    sock = ctl_socket_path(args, cfg)
    if sock is None and not (args.arm or args.dry_run):
        raise ConfigError(
            "--arm",
            False,
            "nothing would arm this run: give --arm, --dry-run, or --ctl-socket "
            "to arm it with `hil ctl arm`",
        )
    duration = daemon_duration(args, cfg, sock)
    if cfg.rig.profile == "cia402":  # its EDS before any bus (a bad one: status 2)
        from hil.daemon.cia402_rig import Cia402Settings

        Cia402Settings.from_config(cfg).check_eds()
    requested = checked_requested_bitrate(cfg.bus, args)  # a bad one: status 2, nothing opened
    proto = Protocol(cfg.bus.node_id, cfg.bus.id_base)
    checked_bus_load(cfg, proto, requested.bitrate)  # the plan at the bitrate asked for
    instance = check_instance(args.instance or "hil")
    live = live_options(args, cfg)  # before the bus: a busy port or no foxglove-sdk is status 2
    try:  # the bus first: a bus that cannot be opened leaves no log behind
        raw_bus = open_bus_from(cfg.bus, args)
    except BusOpenError as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 2
    bitrate = bitrate_in_effect(raw_bus, requested)  # SocketCAN's own, or passed, or nominal
    try:  # the plan at the bitrate in effect, one daemon per rig (bus and node), then the log
        checked_bus_load(cfg, proto, bitrate)
        lock = RigLock(rig_lock_key_of_bus(raw_bus, cfg.bus.node_id, cfg.bus.id_base)).acquire()
        sink = open_log(
            args,
            cfg,
            min(duration, 3600.0),
            "hil run",
            live=live,
            time_base=time_base(args.lockstep),
        )
    except BaseException:
        raw_bus.shutdown()
        raise
    if live and not (args.quiet or args.json):
        print(f"hil run: {announcement(live)}", file=sys.stderr)
    progress = Progress(f"hil run {Path(args.config).name}", args.quiet or args.json)
    try:
        result = _run_loop(
            args, cfg, proto, raw_bus, sink, duration, bitrate, progress, sock, instance
        )
    finally:
        progress.done()
        res = sink.close()
        log = res if res.path is not None else None
        raw_bus.shutdown()
        lock.release()
    s = summary(
        cfg, result, config_path=str(args.config), log=log, wall_s=time.perf_counter() - wall0
    )
    emit_summary(s, "run", as_json=args.json)
    return 0 if result.state in ("finished", "stopped") and (log is None or log.whole) else 1


class _Profile:
    """A rig profile other than hilrig: its factory, its receive filters, its start-up."""

    def __init__(self, cfg):
        from hil.daemon.cia402_rig import Cia402Settings, cia402_profile

        self.make = cia402_profile(cfg)
        self.filters = Cia402Settings.from_config(cfg).filters()

    @staticmethod
    def start(loop) -> None:
        """Before the first cycle: the link follows the supervisor and starts the drive."""
        loop.rig.follow(loop.supervisor)
        loop.rig.start_up()


def _rig_profile(cfg) -> _Profile | None:
    """``rig.profile``: None for hilrig (the loop's default link)."""
    return _Profile(cfg) if cfg.rig.profile == "cia402" else None


def profile_errors(profile: _Profile | None) -> tuple[type[BaseException], ...]:
    """The start-up errors of a profile, ended as an ``error`` result (exit status 1)."""
    if profile is None:
        return ()
    from hil.daemon.cia402_rig import Cia402StartError

    return (Cia402StartError,)


def _run_loop(args, cfg, proto, raw_bus, sink, duration, bitrate, progress, sock, instance):
    """The loop over the opened bus until it ends; a lost bus is an ``error`` result."""
    from drivers.bus import BusLost, RigBus
    from drivers.protocol import DAEMON_LISTEN
    from hil.daemon.bootcount import next_boot_counter
    from hil.daemon.loop import ControlLoop
    from hil.daemon.operator import OperatorDesk
    from hil.daemon.sdnotify import Notifier
    from hil.daemon.timing import MonotonicClock, SimulatedClock, apply_realtime_logged
    from hil.mcapio import CONFIG, config_record

    sink.put(
        CONFIG, config_record(cfg, seq=0, source=str(args.config)), 0 if args.lockstep else None
    )
    profile = _rig_profile(cfg)
    bus = RigBus(
        raw_bus,
        can_filters=proto.filters(DAEMON_LISTEN) if profile is None else profile.filters,
        receive_buffer_bytes=cfg.bus.receive_buffer_bytes,
    )
    boot, boot_warning = next_boot_counter(instance)
    spin_ns = round(cfg.timing.realtime.spin_us * 1e3)
    clock = SimulatedClock() if args.lockstep else MonotonicClock(spin_ns)
    with Stopper() as stop:
        loop = ControlLoop(
            cfg,
            bus,
            clock,
            sink=sink,
            duration_s=duration,
            should_stop=stop,
            on_progress=progress,
            protocol=proto,
            bitrate=bitrate,
            armed=args.arm or args.dry_run,
            dry_run=args.dry_run,
            desk=None if sock is None else OperatorDesk(),
            keep_traces=sock is None,
            boot_counter=boot,
            notifier=Notifier(),
            **({} if profile is None else {"rig_profile": profile.make}),
        )
        loop.event("info", f"daemon boot counter {boot} (instance {instance})")
        if boot_warning:
            loop.event("warning", boot_warning)
        if not args.lockstep:
            apply_realtime_logged(cfg.timing.realtime, loop.event)
        loop.event("info", f"bus: {raw_bus.channel_info}")
        if bitrate.warning:
            loop.event("warning", f"bus: {bitrate.warning}")
        try:
            if profile is not None:
                profile.start(loop)
            with control_socket(loop, sock, cfg.operation.ctl_group):
                return loop.run()
        except profile_errors(profile) as exc:
            loop.event("error", f"rig start-up: {exc}")
            loop.result.state, loop.result.reason = "error", f"rig start-up: {exc}"
            return loop.result
        except BusLost as exc:
            loop.result.state, loop.result.reason = "error", str(exc)
            return loop.result
