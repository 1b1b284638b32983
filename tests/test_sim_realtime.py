"""`hil sim --wall-clock` schedules its loop as `hil run` does (``timing.realtime``).

A practice daemon on a rig PC, or a soak on a loaded machine, needs the loop's SCHED_FIFO
priority as much as the real one does; a lockstep sim runs as fast as it can and leaves the
process alone. Checked in a child process (SCHED_FIFO must not leak into the test run), from
the events its log holds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from hil.mcapio import EVENTS, LogReader
from tests.stall_tolerant import stall_tolerant, write_config

PRIORITY = 3


def _events(tmp_path: Path, *extra: str) -> list[dict]:
    d = stall_tolerant()
    d["timing"]["realtime"] = {"sched_fifo_priority": PRIORITY, "gil_switch_interval_s": 0.0003}
    config = write_config(d, tmp_path / "rt.yaml")
    r = subprocess.run(
        [sys.executable, "-m", "hil", "sim", str(config), "--duration", "0.2", "--json", "-q"]
        + ["--log-dir", str(tmp_path / "logs"), *extra],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "XDG_RUNTIME_DIR": str(tmp_path)},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    log = json.loads(r.stdout)["log"]
    return [json.loads(m.data) for m in LogReader(log).messages() if m.topic == EVENTS]


def _can_use_fifo() -> bool:
    try:
        return os.sched_get_priority_max(os.SCHED_FIFO) >= PRIORITY and (
            os.geteuid() == 0 or os.sched_getscheduler(0) == os.SCHED_FIFO
        )
    except OSError:
        return False


def test_a_wall_clock_sim_applies_timing_realtime(tmp_path: Path) -> None:
    messages = [e["message"] for e in _events(tmp_path, "--wall-clock", "--arm")]
    realtime = [m for m in messages if m.startswith("realtime: ")]
    assert "realtime: sys.setswitchinterval(0.0003 s)" in realtime, messages
    fifo = [m for m in realtime if "SCHED_FIFO" in m]
    assert len(fifo) == 1, realtime
    if _can_use_fifo():  # root here: applied, else a warning that says why not
        assert fifo == [f"realtime: SCHED_FIFO priority {PRIORITY}"]
    else:
        assert "failed" in fifo[0]


def test_a_lockstep_sim_leaves_the_scheduling_alone(tmp_path: Path) -> None:
    messages = [e["message"] for e in _events(tmp_path)]
    assert not [m for m in messages if m.startswith("realtime: ")], messages
