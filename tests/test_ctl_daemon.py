"""Operating a running daemon through its control socket: `hil sim --wall-clock` as a real
process, `hil ctl` requests over the real Unix socket, the log read back.

The sequence is the operations issue's: arm -> running -> setpoint change -> `set` a gain ->
a refused `set` (the config untouched) -> stop (the setpoint ramp in the log, then mode 0)
-> estop -> arm refused -> reset -> arm -> running -> shutdown (exit 0, the log complete).
The ramp is checked against its closed form, cycle by cycle, from the log.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.commands.ctl import CtlClient
from hil.mcapio import LogReader
from tests.stall_tolerant import stall_tolerant, write_config
from tests.test_supervisor import STABLE

ROOT = Path(__file__).resolve().parent.parent
RAMP = 400.0  # rad/s^2
PERIOD = 0.005


def _config(tmp_path: Path) -> Path:
    d = stall_tolerant(STABLE)  # a loaded CI machine must not FAULT on its stalls here
    # 200 Hz
    d["timing"].update(period_s=PERIOD, encoder_timeout_s=0.004)
    d["operation"].update(stop_ramp_rad_s2=RAMP, stop_hold_s=0.02)
    d["limits"].update(speed_max_rad_s=200.0)
    d["setpoint"]["steps"] = [[0.0, 40.0]]
    return write_config(d, tmp_path / "op.yaml")


def _wait(what: str, cond, timeout_s: float = 60.0):
    """Poll ``cond`` until it returns a truthy value (the daemon's own pace), or fail."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        got = cond()
        if got:
            return got
        time.sleep(0.02)
    pytest.fail(f"timed out waiting for {what}")


def _state(c: CtlClient) -> str:
    return c.request({"cmd": "status"})["state"]


def test_an_operator_runs_a_wall_clock_sim_through_hil_ctl(tmp_path):
    sock = tmp_path / "ctl.sock"
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "hil", "sim", str(_config(tmp_path)), "--wall-clock"]
    cmd += ["--ctl-socket", str(sock), "--duration", "120", "--json", "-q", "--log-dir", str(logs)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        _wait("the control socket", lambda: sock.exists() or proc.poll() is not None)
        assert proc.poll() is None, proc.communicate()
        with CtlClient(sock, timeout_s=10.0) as c:
            _sequence(c)
            reply = c.request({"cmd": "shutdown"})
            assert reply["ok"], reply
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["state"] == "stopped" and summary["log_complete"], summary
    _check_log(Path(summary["log"]))


def _sequence(c: CtlClient) -> None:
    _wait("ready", lambda: _state(c) == "ready")
    assert _state(c) == "ready"  # not armed by starting
    assert c.request({"cmd": "arm"})["ok"]
    _wait("running", lambda: _state(c) == "running")
    assert c.request({"cmd": "setpoint", "value": 60.0})["ok"]
    refused = c.request({"cmd": "setpoint", "value": 500.0})  # beyond limits.speed_max_rad_s
    assert not refused["ok"] and "speed_max_rad_s" in refused["error"]
    reply = c.request({"cmd": "set", "values": {"controller.kp": 0.45}})
    assert reply["ok"] and reply["changed"] == ["controller.kp"], reply
    rev = c.request({"cmd": "status"})["config_revision"]
    assert rev == 1
    looser = c.request({"cmd": "set", "values": {"limits.output_max": 100.0}})
    assert not looser["ok"] and "only tighten" in looser["error"]
    assert c.request({"cmd": "status"})["config_revision"] == rev  # untouched
    _wait("the speed near 60", lambda: abs(c.request({"cmd": "status"})["speed_rad_s"] - 60) < 6)
    assert c.request({"cmd": "stop"})["ok"]
    _wait("stopped", lambda: _state(c) == "stopped")
    assert c.request({"cmd": "estop"})["ok"] and _state(c) == "fault"
    again = c.request({"cmd": "arm"})
    assert not again["ok"] and "reset first" in again["error"]
    assert c.request({"cmd": "reset"})["ok"]
    _wait("ready after reset", lambda: _state(c) == "ready")
    assert c.request({"cmd": "arm"})["ok"]
    _wait("running again", lambda: _state(c) == "running")
    prof = c.request({"cmd": "profile", "setpoint": {"steps": [[0.0, 30.0], [0.2, 35.0]]}})
    assert prof["ok"], prof
    _wait("the profile's 35", lambda: c.request({"cmd": "status"})["setpoint_rad_s"] == 35.0)
    too_fast = c.request({"cmd": "profile", "setpoint": {"steps": [[0.0, 30.0], [0.2, 350.0]]}})
    assert not too_fast["ok"] and "speed_max_rad_s" in too_fast["error"]


def _check_log(path: Path) -> None:
    by = LogReader(path).by_topic()
    cycles = by["/hil/cycle"]
    states = [r["state"] for r in cycles]
    i0 = states.index("stopping")
    i1 = states.index("stopped", i0)
    ramp = cycles[i0:i1]
    # the ramp in closed form: sp0 - k * rate * T per deadline (skipped ones included, also
    # those skipped just before the first stopping cycle: it counts them, as every cycle does)
    sp0 = 60.0
    for r in ramp:
        k = r["seq"] - ramp[0]["seq"] + 1 + ramp[0]["skipped_cycles"]
        want = max(0.0, sp0 - k * RAMP * PERIOD)
        assert r["setpoint_rad_s"] == pytest.approx(want, abs=1e-9), r["seq"]
        assert r["command_mode"] != 0  # closed loop down to zero
    assert ramp[-1]["setpoint_rad_s"] == 0.0
    assert cycles[i1]["command_mode"] == 0 and cycles[i1]["flags"] & 1 == 0  # then mode 0
    fault = states.index("fault", i1)
    assert all(r["command_mode"] == 0 for r in cycles[fault:] if r["state"] == "fault")
    revs = [r for r in by["/hil/config"] if r["revision"] == 1]
    assert len(revs) == 1 and revs[0]["changed"] == ["controller.kp"]
    assert revs[0]["config"]["controller"]["kp"] == 0.45 and "seq" in revs[0]
    assert cycles[-1]["command_mode"] == 0 or states[-1] != "running"
    events = [e["message"] for e in by["/hil/events"]]
    assert any(m.startswith("ctl arm from uid") and "accepted" in m for m in events), events
    assert any(m.startswith("ctl set from uid") and "refused" in m for m in events), events


def test_sd_notify_ready_status_and_watchdog_reach_a_notify_socket(tmp_path):
    """`hil sim --wall-clock` under systemd's protocol: a real datagram socket as
    NOTIFY_SOCKET; READY=1 comes once the state is ready, STATUS= lines follow the states,
    WATCHDOG=1 arrives while the loop runs (WATCHDOG_USEC 0.4 s: a ping at least every 0.2 s)."""
    import os
    import socket

    addr = str(tmp_path / "notify")
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(addr)
    rx.settimeout(30.0)
    sock = tmp_path / "ctl.sock"
    env = {**os.environ, "NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "400000"}
    cmd = [sys.executable, "-m", "hil", "sim", str(_config(tmp_path)), "--wall-clock", "--arm"]
    cmd += ["--ctl-socket", str(sock), "--duration", "3", "--no-log", "--json", "-q"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    got: list[str] = []
    try:
        while not any(m.startswith("STOPPING=1") for m in got):
            got += rx.recv(4096).decode().splitlines()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        rx.close()
    assert proc.returncode == 0
    ready = got.index("READY=1")  # armed from the start: ready and running in one cycle
    assert got[ready + 1] == "STATUS=running", got[: ready + 3]
    assert got.count("WATCHDOG=1") >= 5  # ~2 s of running at one ping per 0.2 s at least
