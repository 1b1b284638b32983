"""A short session on vcan0, captured by can-utils' candump, decodes with the DBC through
`python -m cantools decode drivers/rig.dbc`.

The emulator runs here in a thread on its own SocketCAN socket (its process behaviour is
tests/vcan/test_emulator_vcan.py), which spares one slow process start in the VM.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace

import can
import pytest

from drivers.bus import RigBus
from drivers.protocol import DEFAULT_DBC, RIG_RX
from hil.config import load_config
from plant_emulator.emulator import Emulator, EmulatorSettings, serve
from plant_emulator.models import make_plant
from tests.vcan.test_emulator_vcan import BASE_CONFIG, PROTO, Master

pytestmark = pytest.mark.vcan


def _default_stop_signals() -> None:
    """In a child before exec: SIGINT/SIGTERM at their defaults, unblocked (a suite run in the
    background, ``make test &`` or nohup, ignores SIGINT, and exec keeps SIG_IGN)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))


def _capture_command(channel: str, out_path) -> list[str]:
    if shutil.which("candump"):
        return ["candump", channel]  # the default format, as in `candump vcan0 | ...`
    # no can-utils: python-can's logger writes candump's log format instead
    return [
        sys.executable,
        "-m",
        "can.logger",
        "-i",
        "socketcan",
        "-c",
        channel,
        "-f",
        str(out_path),
    ]


def test_candump_session_decodes_with_the_dbc(vcan_channel, tmp_path) -> None:
    cfg = load_config(BASE_CONFIG)
    settings = replace(EmulatorSettings.from_config(cfg), watchdog_s=60.0, sync_timeout_s=60.0)
    log = tmp_path / "session.log"
    capture_cmd = _capture_command(vcan_channel, log)
    with open(log, "w") as fh:
        capture = subprocess.Popen(
            capture_cmd,
            stdout=fh if capture_cmd[0] == "candump" else None,
            preexec_fn=_default_stop_signals,
        )
    time.sleep(1.0)  # candump is listening before the session starts
    master = Master(vcan_channel)
    emulator = Emulator(settings, make_plant(cfg.rig, cfg.encoder), boot_counter=5)
    rig_bus = RigBus(
        can.Bus(interface="socketcan", channel=vcan_channel), can_filters=PROTO.filters(RIG_RX)
    )
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(rig_bus, emulator, stop.is_set), daemon=True)
    thread.start()
    try:
        master.wait("HEARTBEAT")
        for seq in range(20):
            master.sync(seq)
            master.command(seq, 0.25 * seq)
        stop.set()
        thread.join(30)
        master.wait(
            "HEARTBEAT", lambda v: v["state"] == PROTO.choices("HEARTBEAT", "state")["stopped"]
        )
        time.sleep(0.5)  # let the capture write the last frames
    finally:
        stop.set()
        rig_bus.shutdown()
        master.close()
        capture.send_signal(signal.SIGINT)
        capture.wait(timeout=60)
    text = log.read_text()
    assert len(text.splitlines()) >= 60, text[:500]
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DEFAULT_DBC)],
        input=text,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert decoded.returncode == 0, decoded.stderr
    out = decoded.stdout
    assert out.count("SYNC(") == 20 and out.count("ENCODER(") == 20 and out.count("COMMAND(") == 20
    assert "seq: 19" in out and "rig_time_us: 19000" in out
    assert "mode: torque_nm" in out and "enable: enable" in out
    assert "state: boot_up" in out and "state: stopped" in out and "boot_counter: 5" in out
