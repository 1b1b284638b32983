"""`hil replay` on a `hil run` log made on vcan0, all three modes: --check passes bit for
bit, the what-if runs the same setpoints against another controller, and --bus puts the
daemon's own frames (SYNC, DAEMON_HEARTBEAT; no COMMAND) back on vcan0, where a raw
socketcan bus receives exactly the logged ones, in order, with their bytes.

The run is `hil run --lockstep` against `hil emulate --lockstep` (fixtures of
tests/vcan/test_daemon_vcan.py): 300 cycles running, then the stop ramp and mode 0, all
through SocketCAN. Lockstep, because a realtime run in the emulated VM may never see an
ENCODER within its timeout and so never leave init (a first run of this test at a 10 ms
period did not reach running in 1.5 s); skipped deadlines, held samples and saturation are
checked on the host (tests/test_replay_check.py). Behaviour only.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import can
import pytest

from drivers.protocol import HEARTBEAT
from hil.mcapio import LogReader
from tests.test_replay_bus import COMMAND, DAEMON_HB, SYNC  # ids from the DBC text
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
    cfg = write_config(tmp_path, vcan_channel, "replayed", 3.0)
    watcher = Watcher(vcan_channel, HEARTBEAT)
    emu = start_emulator(cfg, tmp_path, "--lockstep")
    try:
        watcher.wait(HEARTBEAT)
        watcher.close()
        rc, out, err = finish(hil_run(cfg, "--lockstep", "--duration", "0.3"))
        assert rc == 0, err
    finally:
        stop(emu)
        watcher.close()
    s = json.loads(out)
    log = Path(s["log"])
    cycles = list(LogReader(log).records("/hil/cycle"))
    states = [c["state"] for c in cycles]
    assert states.count("running") == 300 and "stopping" in states, s
    print(f"hil run log: {len(cycles)} cycles, {s['encoder_missing']} missing ENCODERs")
    rc, out, err = _hil("replay", str(log), "--check", "--json")
    assert rc == 0, (out, err)
    d = json.loads(out)
    assert d["ok"] and d["compared"] == len(cycles), d
    print(f"hil replay --check: {json.dumps(d)}")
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
    print(f"hil replay --controller ma_hori_paper.yaml: {json.dumps(w)}")

    _bus_replay(log, vcan_channel)


def _bus_replay(log: Path, channel: str) -> None:
    """--bus with the default selection, received on vcan0 by a raw socketcan bus."""
    logged = [
        (r["arbitration_id"], r["data"])
        for r in LogReader(log).records("/can/tx")
        if r["arbitration_id"] in (SYNC, DAEMON_HB)
    ]
    # read while the replay runs: a socket left unread holds only ~280 frames (rmem_default)
    rx = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False)
    got: list[tuple[int, list[int]]] = []
    done = threading.Event()

    def receive() -> None:  # until the replay is done and the bus has been quiet 0.5 s
        while True:
            m = rx.recv(timeout=0.5)
            if m is not None:
                got.append((m.arbitration_id, list(m.data)))
            elif done.is_set():
                return

    reader = threading.Thread(target=receive, daemon=True)
    reader.start()
    try:
        rc, out, err = _hil("replay", str(log), "--bus", f"socketcan:{channel}", "--json", "-q")
    finally:
        done.set()
        reader.join(timeout=10)
        rx.shutdown()
    assert rc == 0, (out, err)
    d = json.loads(out)
    print(f"hil replay --bus on {channel}: {json.dumps(d)}")
    assert got == logged and logged, (len(got), len(logged))
    assert COMMAND not in {i for i, _ in got}
