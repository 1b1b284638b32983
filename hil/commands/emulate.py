"""`hil emulate CONFIG [bus args] [--lockstep|--realtime]`: the plant emulator process."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from drivers.bus import BusLost, BusOpenError, RigBus, bus_kwargs_from, open_bus
from drivers.protocol import RIG_RX
from hil.commands.common import add_bus_arguments
from hil.config import load_config
from hil.schema import ConfigError
from plant_emulator.emulator import Emulator, EmulatorSettings, serve

HELP = "play the rig on a CAN bus (plant emulator process)"
DESCRIPTION = """\
Play the rig of CONFIG on a CAN bus: answer each SYNC with ENCODER, apply COMMAND per the
config's cycle mode through the drive model (its saturation included), run the command
watchdog and SYNC-loss timeout on the monotonic clock, send HEARTBEAT with a boot counter.
The true plant state goes to its own MCAP (topic /plant/state, keyed by seq), never onto the
control bus. The bus comes from the config's bus section, overridden by -i/-c/-b, with
python-can's config file and CAN_* environment filling in what neither sets.
Exit status: 0 after SIGINT/SIGTERM or --duration, 2 for a bad config or a bus that
cannot be opened, 1 if the bus is lost while running."""

PLANT_STATE_TOPIC = "/plant/state"


def add_arguments(parser: argparse.ArgumentParser) -> None:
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


def default_boot_file(node_id: int) -> Path:
    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return state / "hil" / f"emulator-node{node_id}.boot"


def next_boot_counter(path: Path) -> int:
    """Read, increment (mod 256) and store the boot counter; 0 on the first boot."""
    try:
        previous = int(path.read_text().strip())
        counter = (previous + 1) % 256
    except (OSError, ValueError):
        counter = 0
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(f"{counter}\n")
        os.replace(tmp, path)
    except OSError as exc:
        print(
            f"hil emulate: warning: cannot store the boot counter in {path}: {exc}", file=sys.stderr
        )
    return counter


def _state_sink(args: argparse.Namespace, cfg, settings: EmulatorSettings):
    """The plant-state MCAP sink and the on_state hook that feeds it (None when disabled)."""
    if args.no_state_log or not cfg.logging.enabled:
        return None, None
    from hil.mcapio import open_sink

    sink = open_sink(
        args.state_log,
        cfg.logging,
        run_name=f"{cfg.name}-emulator",
        metadata={
            "role": "plant_emulator",
            "config": args.config,
            "plant_clock": settings.plant_clock,
            "cycle_mode": settings.cycle_mode,
        },
    )
    lockstep = settings.plant_clock == "lockstep"

    def on_state(record: dict) -> None:
        # lockstep: log time is simulated time; realtime: epoch ns (the sink's default)
        sink.put(
            PLANT_STATE_TOPIC,
            record,
            log_time_ns=round(record["plant_time_s"] * 1e9) if lockstep else None,
        )

    return sink, on_state


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    try:
        settings = EmulatorSettings.from_config(cfg, plant_clock=args.plant_clock)
    except ValueError as exc:
        raise ConfigError("timing", args.plant_clock, str(exc), args.config) from None
    from plant_emulator.models import make_plant

    plant = make_plant(cfg.rig, cfg.encoder, seed=args.seed)
    kwargs = bus_kwargs_from(
        interface=cfg.bus.interface,
        channel=cfg.bus.channel,
        bitrate=cfg.bus.bitrate,
        context=cfg.bus.context,
        namespace=args,
    )
    try:
        raw_bus = open_bus(**kwargs)
    except BusOpenError as exc:
        print(f"hil emulate: {exc}", file=sys.stderr)
        return 2
    boot_file = Path(args.boot_file) if args.boot_file else default_boot_file(settings.node_id)
    boot = next_boot_counter(boot_file)
    sink = None
    status = 0
    try:
        emulator = Emulator(settings, plant, boot_counter=boot)
        bus = RigBus(
            raw_bus,
            can_filters=emulator.proto.filters(RIG_RX),
            receive_buffer_bytes=cfg.bus.receive_buffer_bytes,
        )
        sink, emulator.on_state = _state_sink(args, cfg, settings)
        stop = threading.Event()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: stop.set())
        end = None if args.duration is None else time.monotonic() + args.duration
        if not args.quiet:
            print(
                f"hil emulate: node {settings.node_id} on {raw_bus.channel_info}, "
                f"{settings.plant_clock}, {settings.cycle_mode}, boot {boot}",
                file=sys.stderr,
                flush=True,
            )
        cpu0, wall0 = time.process_time(), time.monotonic()
        try:
            serve(
                bus,
                emulator,
                lambda: stop.is_set() or (end is not None and time.monotonic() >= end),
            )
        except BusLost as exc:
            print(f"hil emulate: {exc}", file=sys.stderr)
            status = 1
        counters = {
            **emulator.counters(),
            "bus": dict(bus.stats),
            "boot_counter": boot,
            "serve_cpu_s": time.process_time() - cpu0,
            "serve_wall_s": time.monotonic() - wall0,
        }
        if args.stats_json:
            Path(args.stats_json).write_text(json.dumps(counters, indent=1))
        if not args.quiet:
            print(f"hil emulate: stopped: {json.dumps(counters)}", file=sys.stderr)
    finally:
        if sink is not None:
            sink.close()
        raw_bus.shutdown()
    return status
