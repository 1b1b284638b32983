"""Frames written in candump's log format (python-can's CanutilsLogWriter) decode with cantools.

The same check against can-utils' own candump on a real vcan0 is tests/vcan/test_candump_vcan.py.
"""

from __future__ import annotations

import subprocess
import sys
import uuid

import can

from drivers.protocol import DEFAULT_DBC, Protocol
from hil.config import load_config
from plant_emulator.emulator import Emulator, EmulatorSettings
from plant_emulator.models import make_plant

CFG = load_config("configs/ma_hori_stable.yaml")
PROTO = Protocol()


def test_logged_session_decodes_with_python_m_cantools(tmp_path) -> None:
    log = tmp_path / "session.log"
    em = Emulator(
        EmulatorSettings.from_config(CFG), make_plant(CFG.rig, CFG.encoder), clock=lambda: 0.0
    )
    writer = can.CanutilsLogWriter(str(log), channel=f"vcan-{uuid.uuid4().hex[:4]}")
    t = 0.0

    def put(msg: can.Message) -> None:
        nonlocal t
        t += 0.0001
        msg.timestamp = t
        writer.on_message_received(msg)

    for m in em.start(0.0):
        put(m)
    for seq in range(10):
        sync = PROTO.message("SYNC", {"seq": seq})
        put(sync)
        for m in em.handle(sync, 0.0):
            put(m)
        cmd = PROTO.message(
            "COMMAND",
            {"value": 0.5, "seq": seq, "mode": 1, "enable": 1, "fault_reset": 0, "saturated": 0},
        )
        put(cmd)
        em.handle(cmd, 0.0)
    writer.stop()
    r = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DEFAULT_DBC)],
        input=log.read_text(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert out.count("SYNC(") == 10 and out.count("ENCODER(") == 10 and out.count("COMMAND(") == 10
    assert "state: boot_up" in out and "rig_time_us: 9000 us" in out and "mode: torque_nm" in out
