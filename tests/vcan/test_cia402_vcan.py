"""The CiA 402 profile on vcan0: `hil emulate --profile cia402` and `hil run` as two processes.

Lockstep (the VM is ~6x slower than a host): the step experiment of configs/ma_hori_cia402.yaml,
the statusword walk up to operation enabled in the run's events and, from the drive's own
exit counters, the walk back down on the stop. A third socket waits for the drive's
heartbeat (0x701) to know it is up, never how fast.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
import yaml

from hil.mcapio import LogReader
from tests.vcan.test_daemon_vcan import ROOT, START_TIMEOUT_S, finish, hil_run, start_emulator, stop

pytestmark = pytest.mark.vcan

CONFIG = ROOT / "configs" / "ma_hori_cia402.yaml"
UP = ["switch on disabled", "ready to switch on", "switched on", "operation enabled"]


def _config(tmp_path: Path, channel: str) -> Path:
    data = yaml.safe_load(CONFIG.read_text())
    data["bus"] = {"interface": "socketcan", "channel": channel}
    data["rig"].update(watchdog_s=5.0, sync_timeout_s=5.0)
    data["operation"] = {"rig_heartbeat_timeout_s": 5.0}  # a loaded VM stalls the drive
    data["logging"] = {"dir": str(tmp_path / "logs")}
    path = tmp_path / "cia402.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _wait_heartbeat(channel: str, node_id: int = 1) -> None:
    filters = [{"can_id": 0x700 + node_id, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=channel, can_filters=filters) as bus:
        assert bus.recv(START_TIMEOUT_S) is not None, "the drive never sent boot-up"


def test_cia402_step_experiment_and_state_walk_on_vcan(vcan_channel, tmp_path) -> None:
    cfg = _config(tmp_path, vcan_channel)
    stats = tmp_path / "drive.json"
    emu = start_emulator(
        cfg, tmp_path, "--lockstep", "--profile", "cia402", "--stats-json", str(stats)
    )
    try:
        _wait_heartbeat(vcan_channel)
        rc, out, err = finish(hil_run(cfg, "--lockstep", "--duration", "0.3"))
        assert rc == 0, err
        s = json.loads(out)
        assert s["state"] == "finished" and s["encoder_missing"] == 0, s
        by = LogReader(s["log"]).by_topic()
        cyc = by["/hil/cycle"]
        running = [c for c in cyc if c["state"] == "running"]
        # running from the cycle the drive's heartbeat (100 ms of wall time) made it ready
        # to the 300th, then the stop ramp: the 50 rad/s step under way
        assert len(running) >= 100 and running[-1]["seq"] == 299, len(running)
        assert running[-1]["speed_rad_s"] > 30, running[-1]
        assert cyc[-1]["state"] == "stopped"
        walk = [
            m["message"].split("-> ")[1]
            for m in by["/hil/events"]
            if m["message"].startswith("cia402: drive ")
            and "->" in m["message"]
            and "NMT" not in m["message"]
        ]
        assert walk == UP, walk
    finally:
        stop(emu)
    counters = json.loads(stats.read_text())
    assert counters["states"] == [*UP, "ready to switch on"], counters  # down by shutdown (8)
