"""The emulator process: its command-line options and its run, for both entry points.

``python -m plant_emulator ARGS`` (``plant_emulator/__main__.py``) and ``hil emulate ARGS``
(``hil/commands/emulate.py``) build their parsers with :func:`add_arguments` and call
:func:`run`; the hil command depends on this package, never the other way round. From hil it
uses the config (:mod:`hil.config`, :mod:`hil.schema`) and the MCAP sink (:mod:`hil.mcapio`).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from drivers.bus import BusLost, BusOpenError, RigBus, add_bus_arguments, open_bus_from
from hil.mcapio.topics import PLANT_STATE
from hil.schema import ConfigError

#: exit statuses (EXIT_CONFIG is hil.commands.common.EXIT_CONFIG: a test checks they agree)
EXIT_OK, EXIT_BUS_LOST, EXIT_CONFIG = 0, 1, 2

DESCRIPTION = f"""\
Play the rig of CONFIG on a CAN bus: answer each SYNC with ENCODER, apply COMMAND per the
config's cycle mode through the drive model (its saturation included), run the command
watchdog and SYNC-loss timeout on the monotonic clock, send HEARTBEAT with a boot counter.
The true plant state goes to its own MCAP (topic {PLANT_STATE}, keyed by seq), never onto the
control bus. The bus comes from the config's bus section, overridden by -i/-c/-b, with
python-can's config file and CAN_* environment filling in what neither sets.
Exit status: 0 after SIGINT/SIGTERM or --duration, 2 for a bad config or a bus that
cannot be opened, 1 if the bus is lost while running."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The emulator's options (``hil emulate`` and ``python -m plant_emulator`` alike)."""
    parser.add_argument("config", help="YAML experiment config")
    add_bus_arguments(parser)
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument(
        "--lockstep",
        dest="plant_clock",
        action="store_const",
        const="lockstep",
        help="plant time advances by (seq delta) x T per SYNC (overrides timing.plant_clock)",
    )
    clock.add_argument(
        "--realtime",
        dest="plant_clock",
        action="store_const",
        const="realtime",
        help="plant time follows the monotonic clock (overrides timing.plant_clock)",
    )
    parser.add_argument(
        "--profile",
        choices=("hilrig", "cia402"),
        help="the rig profile to play: hilrig (the DBC) or cia402 (a CANopen CiA 402 drive, "
        "node cia402.node_id); default: the config's rig.profile",
    )
    parser.add_argument("--seed", type=int, default=0, help="encoder-noise seed (default 0)")
    parser.add_argument(
        "--boot-file",
        metavar="FILE",
        help="where the boot counter persists (default $XDG_STATE_HOME/hil/emulator-nodeN.boot)",
    )
    parser.add_argument(
        "--state-log",
        metavar="PATH",
        help="MCAP file or folder for the plant state (default: the config's logging.dir)",
    )
    parser.add_argument(
        "--no-state-log", action="store_true", help="do not write the plant state at all"
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds of wall-clock time"
    )
    parser.add_argument(
        "--stats-json", metavar="FILE", help="write the exit counters (frames, faults) as JSON"
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="no start/stop lines")


def build_parser(prog: str = "python -m plant_emulator") -> argparse.ArgumentParser:
    """The standalone parser (``hil emulate`` gets the same options via :func:`add_arguments`)."""
    parser = argparse.ArgumentParser(
        prog=prog, description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_arguments(parser)
    return parser


def _state_sink(args: argparse.Namespace, cfg, settings):
    """The plant-state MCAP sink and the on_state hook that feeds it (None when disabled)."""
    if args.no_state_log or not cfg.logging.enabled:
        return None, None
    from hil.mcapio import open_sink
    from hil.mcapio.meta import time_base

    sink = open_sink(
        args.state_log,
        cfg.logging,
        run_name=f"{cfg.name}-emulator",
        metadata={
            "role": "plant_emulator",
            "config": args.config,
            "plant_clock": settings.plant_clock,
            "cycle_mode": settings.cycle_mode,
            "time_base": time_base(settings.plant_clock == "lockstep"),
        },
    )
    lockstep = settings.plant_clock == "lockstep"

    def on_state(record: dict) -> None:
        # lockstep: log time is simulated time; realtime: epoch ns (the sink's default)
        sink.put(
            PLANT_STATE,
            record,
            log_time_ns=round(record["plant_time_s"] * 1e9) if lockstep else None,
        )

    return sink, on_state


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM or ``--duration``; a bad config raises ConfigError (status 2)."""
    # imported here, not at the top: `--help` needs none of it (cantools, numpy, yaml)
    from drivers.protocol import HEARTBEAT, RIG_RX, Protocol
    from hil.config import load_config
    from plant_emulator.boot import default_boot_file, next_boot_counter
    from plant_emulator.emulator import Emulator, EmulatorSettings
    from plant_emulator.models import make_plant

    cfg = load_config(args.config)
    if (getattr(args, "profile", None) or cfg.rig.profile) == "cia402":
        return _run_cia402(args, cfg)
    try:
        settings = EmulatorSettings.from_config(cfg, plant_clock=args.plant_clock)
    except ConfigError as exc:
        raise exc.with_file(args.config) from None
    plant = make_plant(cfg.rig, cfg.encoder, seed=args.seed)
    try:
        raw_bus = open_bus_from(cfg.bus, args)
    except BusOpenError as exc:
        print(f"hil emulate: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    sink = None
    status = EXIT_OK
    try:
        proto = Protocol(settings.node_id, settings.id_base)
        boot_file = Path(args.boot_file) if args.boot_file else default_boot_file(settings.node_id)
        boot = next_boot_counter(boot_file, proto.modulus(HEARTBEAT, "boot_counter"))
        emulator = Emulator(settings, plant, boot_counter=boot, protocol=proto)
        bus = RigBus(
            raw_bus,
            can_filters=proto.filters(RIG_RX),
            receive_buffer_bytes=cfg.bus.receive_buffer_bytes,
        )
        sink, emulator.on_state = _state_sink(args, cfg, settings)
        until = _until_stopped(args)
        if not args.quiet:
            print(
                f"hil emulate: node {settings.node_id} on {raw_bus.channel_info}, "
                f"{settings.plant_clock}, {settings.cycle_mode}, boot {boot}",
                file=sys.stderr,
                flush=True,
            )
        cpu0, wall0 = time.process_time(), time.monotonic()
        status = _serve(bus, emulator, until)
        counters = {
            **emulator.counters(),
            "bus": dict(bus.stats),
            "boot_counter": boot,
            "serve_cpu_s": time.process_time() - cpu0,
            "serve_wall_s": time.monotonic() - wall0,
        }
        _report(args, counters)
    finally:
        if sink is not None:
            sink.close()
        raw_bus.shutdown()
    return status


def _until_stopped(args: argparse.Namespace) -> Callable[[], bool]:
    """The serve loop's end: SIGINT/SIGTERM (when this is the main thread) or --duration."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    end = None if args.duration is None else time.monotonic() + args.duration
    return lambda: stop.is_set() or (end is not None and time.monotonic() >= end)


def _serve(bus, device, until: Callable[[], bool]) -> int:
    """Serve ``device`` (the emulator or the CiA 402 drive) on ``bus``; the exit status."""
    from plant_emulator.emulator import serve

    try:
        serve(bus, device, until)
    except BusLost as exc:
        print(f"hil emulate: {exc}", file=sys.stderr)
        return EXIT_BUS_LOST
    return EXIT_OK


def _report(args: argparse.Namespace, counters: dict) -> None:
    """The counters at the end: to --stats-json, and on stderr unless --quiet."""
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(counters, indent=1))
    if not args.quiet:
        print(f"hil emulate: stopped: {json.dumps(counters)}", file=sys.stderr)


def _run_cia402(args: argparse.Namespace, cfg) -> int:
    """``--profile cia402``: the plant behind an emulated CiA 402 drive (its own NMT, SDO
    server, PDOs and state machine: plant_emulator/cia402_drive.py)."""
    from plant_emulator.cia402_drive import Cia402Drive, DriveSettings
    from plant_emulator.models import make_plant

    if cfg.limits.command_mode != "torque" or hasattr(cfg.rig.model, "input_unit"):
        raise ConfigError(
            "rig.profile",
            "cia402",
            "the emulated CiA 402 drive plays cyclic synchronous torque: a torque-input rig "
            "model and limits.command_mode torque",
        ).with_file(args.config)
    settings = DriveSettings.from_config(cfg, plant_clock=args.plant_clock)
    plant = make_plant(cfg.rig, cfg.encoder, seed=args.seed)
    try:
        raw_bus = open_bus_from(cfg.bus, args)
    except BusOpenError as exc:
        print(f"hil emulate: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    nid = settings.node_id
    ids = (0x000, 0x080, 0x200 + nid, 0x600 + nid)  # NMT, SYNC, RPDO1, SDO requests
    sink, status = None, EXIT_OK
    try:
        drive = Cia402Drive(settings, plant)
        bus = RigBus(
            raw_bus,
            can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids],
            receive_buffer_bytes=cfg.bus.receive_buffer_bytes,
        )
        sink, drive.on_state = _state_sink(args, cfg, settings)
        until = _until_stopped(args)
        if not args.quiet:
            print(
                f"hil emulate: CiA 402 drive node {nid} on {raw_bus.channel_info}, "
                f"{settings.plant_clock}, {settings.cycle_mode}",
                file=sys.stderr,
                flush=True,
            )
        status = _serve(bus, drive, until)
        counters = {**drive.counters(), "bus": dict(bus.stats), "states": drive.state_log}
        _report(args, counters)
    finally:
        if sink is not None:
            sink.close()
        raw_bus.shutdown()
    return status
