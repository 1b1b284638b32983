"""A short emulator session captured by candump (can-utils) decodes with cantools and the DBC."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import pytest

from drivers.protocol import DEFAULT_DBC
from tests.vcan.test_emulator_vcan import START_TIMEOUT_S, EmulatorProcess, Master, write_config

pytestmark = pytest.mark.vcan


def _capture_command(channel: str, out_path) -> list[str]:
    if shutil.which("candump"):
        return ["candump", channel]  # the default format, as in `candump vcan0 | ...`
    # no can-utils: python-can's logger writes the same candump log format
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
    log = tmp_path / "session.log"
    capture_cmd = _capture_command(vcan_channel, log)
    with open(log, "w") as fh:
        capture = subprocess.Popen(capture_cmd, stdout=fh if capture_cmd[0] == "candump" else None)
    config = write_config(tmp_path, vcan_channel, watchdog_s=60.0, sync_timeout_s=60.0)
    master = Master(vcan_channel)
    emu = EmulatorProcess(config, tmp_path, "--lockstep")
    try:
        master.wait("HEARTBEAT", timeout=START_TIMEOUT_S)
        for seq in range(20):
            master.sync(seq)
            master.command(seq, 0.25 * seq)
        rc, _, err = emu.stop()
        assert rc == 0, err
        time.sleep(0.5)  # let the capture see the last frames
    finally:
        emu.stop(signal.SIGKILL)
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
        timeout=120,
    )
    assert decoded.returncode == 0, decoded.stderr
    out = decoded.stdout
    assert out.count("SYNC(") == 20 and out.count("ENCODER(") == 20 and out.count("COMMAND(") == 20
    assert "seq: 19" in out and "rig_time_us: 19000" in out
    assert "mode: torque_nm" in out and "enable: enable" in out
    assert "state: boot_up" in out and "state: stopped" in out
