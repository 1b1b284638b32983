"""`hil sim [CONFIG]`: the daemon loop and the emulator in one process, lockstep, deterministic."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.commands.common import (
    Progress,
    Stopper,
    add_common_arguments,
    add_operation_arguments,
    control_socket,
    ctl_socket_path,
    daemon_duration,
    emit_summary,
    open_log,
    summary,
)
from hil.config import DEFAULT_CONFIG, load_config
from hil.mcapio.live import add_live_arguments, announcement, live_options
from hil.schema import ConfigError

HELP = "daemon loop and emulator in one process, lockstep, on an in-process CAN channel"
DESCRIPTION = """\
Run CONFIG's experiment with the daemon's control loop and the plant emulator in one
process, on an in-process CAN channel (two python-can buses back to back: every frame is
encoded bytes), in lockstep: the plant advances T per SYNC and
the loop runs as fast as the code does. Deterministic: two runs of one config give equal
control fields (seq, counts, speeds, setpoints, commands, flags, plant state) bit for bit.
Logs /hil/cycle, /can/rx, /can/tx, /hil/config, /hil/events, /hil/stats and /plant/state
to one MCAP under logging.dir (log times are simulated time). Prints step metrics per
setpoint step, the saturation share, misses and the real-time factor.
Exit status: 0 when the run ends (or SIGINT/SIGTERM stops it) with its log complete, 1 on a
FAULT, an error or an incomplete log (the writer died, the disk filled, records dropped
because the writer fell behind), 2 for a bad config."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "config",
        nargs="?",
        default=str(DEFAULT_CONFIG),
        help=f"YAML experiment config (default: {DEFAULT_CONFIG.name})",
    )
    add_common_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="encoder-noise seed (default 0)")
    parser.add_argument(
        "--wall-clock",
        action="store_true",
        help="pace the loop by the wall clock (1 kHz, as on a rig) with the control socket on, "
        "so every `hil ctl` command can be practised without CAN; not armed until --arm or "
        "`hil ctl arm`",
    )
    add_operation_arguments(parser)
    add_live_arguments(parser, sim=True)


def run(args: argparse.Namespace) -> int:
    from drivers.protocol import Protocol
    from hil.daemon.busload import checked_bus_load
    from hil.daemon.inprocess_rig import check_sim_config, run_sim
    from hil.mcapio import CONFIG, config_record
    from hil.mcapio.meta import time_base

    wall0 = time.perf_counter()
    cfg = load_config(args.config)
    if args.wall_clock and args.ctl_socket is None:
        args.ctl_socket = ""  # the default socket
    sock = ctl_socket_path(args, cfg) if args.wall_clock else None
    if args.ctl_socket is not None and not args.wall_clock:
        raise ConfigError("--ctl-socket", args.ctl_socket, "needs --wall-clock in hil sim")
    duration = daemon_duration(args, cfg, sock)
    check_sim_config(cfg)
    checked_bus_load(cfg, Protocol.shared(cfg.bus.node_id, cfg.bus.id_base))
    if args.live and not args.wall_clock:
        raise ConfigError(
            "--live",
            True,
            "needs --wall-clock: a lockstep sim runs as fast as the code does, faster than any "
            "viewer could follow",
        )
    live = live_options(args, cfg)
    sink = open_log(
        args,
        cfg,
        min(duration, 3600.0),
        "hil sim",
        live=live,
        time_base=time_base(not args.wall_clock),
    )
    if live and not (args.quiet or args.json):
        print(f"hil sim: {announcement(live)}", file=sys.stderr)
    progress = Progress(f"hil sim {Path(args.config).name}", args.quiet or args.json)
    log = None
    try:
        rec = config_record(cfg, seq=0, source=str(args.config))
        sink.put(CONFIG, rec, None if args.wall_clock else 0)
        with Stopper() as stop:
            sim = run_sim(
                cfg,
                sink,
                duration_s=duration,
                should_stop=stop,
                on_progress=progress,
                seed=args.seed,
                wall_clock=args.wall_clock,
                armed=args.arm or args.dry_run or not args.wall_clock,
                dry_run=args.dry_run,
                serve=(lambda loop: control_socket(loop, sock, cfg.operation.ctl_group))
                if sock
                else None,
                notifier=_notifier() if args.wall_clock else None,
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
    emit_summary(s, "sim", as_json=args.json)
    return 0 if sim.result.state in ("finished", "stopped") and (log is None or log.whole) else 1


def _notifier():
    """systemd's sd_notify for a wall-clock sim (a practice daemon behaves as `hil run`)."""
    from hil.daemon.sdnotify import Notifier

    return Notifier()
