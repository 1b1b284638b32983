"""The CiA 402 rig link's cycle against the hilrig link's: wake-to-COMMAND on the realtime loop.

Both runs are the daemon's realtime loop (CLOCK_MONOTONIC, 2 ms deadlines) on python-can's
virtual bus against the rig's real serve loop in a thread of this process: the hilrig
emulator (SYNC -> ENCODER, COMMAND) and the emulated CiA 402 drive (SYNC -> TPDO, RPDO),
alternated run by run. ``cycle_us`` (wake to COMMAND sent) covers the link's encode and
decode, the wait for the rig's answer (the other thread, sharing the GIL) and the supervisor:
the per-cycle path has no canopen thread in it (the start-up's SDO notifier is stopped
before the loop runs).
"""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import can
import numpy as np

from bench.harness import Comparison, Stats, report
from drivers.bus import RigBus
from drivers.protocol import DAEMON_RX, RIG_RX, Protocol
from hil.config import config_to_dict, load_config, parse_config
from hil.daemon.cia402_rig import Cia402Settings, cia402_profile
from hil.daemon.loop import ControlLoop
from hil.daemon.timing import MonotonicClock
from plant_emulator.cia402_drive import Cia402Drive, DriveSettings
from plant_emulator.emulator import Emulator, EmulatorSettings, serve
from plant_emulator.models import make_plant

ROOT = Path(__file__).resolve().parent.parent
RUN_S = 1.0
ROUNDS = 3


def _config(profile: str):
    d = config_to_dict(load_config(ROOT / "configs" / "ma_hori_cia402.yaml"))
    d["timing"].update(period_s=0.002, encoder_timeout_s=0.0015, max_missed_cycles=1000)
    d["rig"].update(profile=profile, watchdog_s=5.0, sync_timeout_s=5.0)
    d["duration_s"] = RUN_S
    return parse_config(d)


def _run(profile: str) -> np.ndarray:
    cfg = _config(profile)
    channel = f"bench-cia402-{uuid.uuid4().hex}"
    plant = make_plant(cfg.rig, cfg.encoder)
    if profile == "cia402":
        rig, rx = Cia402Drive(DriveSettings.from_config(cfg), plant), None
        filters = Cia402Settings.from_config(cfg).filters()
        kw = {"rig_profile": cia402_profile(cfg)}
    else:
        rig, rx = Emulator(EmulatorSettings.from_config(cfg), plant), Protocol().filters(RIG_RX)
        filters, kw = Protocol().filters(DAEMON_RX), {}
    rig_bus = RigBus(can.Bus(interface="virtual", channel=channel), can_filters=rx)
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(rig_bus, rig, stop.is_set), daemon=True)
    thread.start()
    bus = RigBus(can.Bus(interface="virtual", channel=channel), can_filters=filters)
    try:
        loop = ControlLoop(cfg, bus, MonotonicClock(), armed=True, ramp_at_end=False, **kw)
        if profile == "cia402":
            loop.rig.follow(loop.supervisor)
            loop.rig.start_up()
        res = loop.run()
    finally:
        stop.set()
        thread.join(5)
        bus.shutdown()
        rig_bus.shutdown()
    return np.frombuffer(res.cycle_us, dtype=np.float64).copy()


def cycle_cost() -> list[Comparison]:
    _run("hilrig"), _run("cia402")  # warm-up (imports, the EDS parse)
    cia, hil = [], []
    for _ in range(ROUNDS):
        cia.append(_run("cia402"))
        hil.append(_run("hilrig"))
    return [
        Comparison(
            Stats.from_ns("cia402 link: wake -> COMMAND", np.concatenate(cia) * 1e3),
            Stats.from_ns("hilrig link: wake -> COMMAND", np.concatenate(hil) * 1e3),
            extra={"period_s": 0.002, "run_s": RUN_S, "runs": ROUNDS},
        )
    ]


def main() -> None:
    print(report("cia402", cycle_cost()))


if __name__ == "__main__":
    main()
