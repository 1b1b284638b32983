"""`hil replay` on a `hil run` log made on vcan0: --check passes bit for bit, and the
what-if runs the same setpoints against another controller.

The run is realtime at a 10 ms period against `hil emulate` (fixtures of
tests/vcan/test_daemon_vcan.py): in the VM it overruns and loses ENCODERs, so the log holds
skipped deadlines and held samples, and it ends through the stop ramp. Behaviour only.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.protocol import HEARTBEAT
from hil.mcapio import LogReader
from tests.vcan.test_daemon_vcan import (
    ROOT,
    Watcher,
    finish,
    hil_run,
    start_emulator,
    stop,
    write_config,
)

pytestmark = pytest.mark.vcan


def _hil(*args: str) -> tuple[int, str, str]:
    r = subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, cwd=ROOT, timeout=900
    )
    return r.returncode, r.stdout, r.stderr


def test_replay_check_and_whatif_on_a_hil_run_log(vcan_channel, tmp_path) -> None:
    cfg = write_config(
        tmp_path,
        vcan_channel,
        "replayed",
        5.0,
        period_s=0.01,
        encoder_timeout_s=0.008,
        max_missed_cycles=1000,
    )
    watcher = Watcher(vcan_channel, HEARTBEAT)
    emu = start_emulator(cfg, tmp_path, "--lockstep")
    try:
        watcher.wait(HEARTBEAT)
        watcher.close()
        rc, out, err = finish(hil_run(cfg, "--duration", "1.5"))
        assert rc == 0, err
    finally:
        stop(emu)
        watcher.close()
    s = json.loads(out)
    log = Path(s["log"])
    cycles = list(LogReader(log).records("/hil/cycle"))
    assert any(c["state"] == "running" for c in cycles)
    print(
        f"hil run log: {len(cycles)} cycles, {s['skipped_cycles']} skipped deadlines, "
        f"{s['encoder_missing']} missing ENCODERs"
    )
    rc, out, err = _hil("replay", str(log), "--check", "--json")
    assert rc == 0, (out, err)
    d = json.loads(out)
    assert d["ok"] and d["compared"] == len(cycles), d
    rc, out, err = _hil(
        "replay",
        str(log),
        "--controller",
        str(ROOT / "configs" / "ma_hori_paper.yaml"),
        "--json",
        "--log-dir",
        str(tmp_path / "whatif"),
    )
    assert rc == 0, err
    w = json.loads(out)
    assert w["whatif_log_complete"] and w["whatif"]["steps"], w
    assert w["logged"]["steps"] == s["steps"]  # what hil run printed for its own run
