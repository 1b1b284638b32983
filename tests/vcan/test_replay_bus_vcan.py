"""`hil replay --bus socketcan:vcan0`: the frames arrive on real SocketCAN with their gaps.

A raw python-can socketcan bus on vcan0 receives (kernel receive timestamps, SO_TIMESTAMPNS);
each frame's arrival is compared with its logged time over the rate, after removing the
common offset (the median), and the p99 of that error is reported. It is asserted (within
1 ms, the issue's bound) only natively: in the suite's VM (``HIL_IN_VM``, software
emulation, ~6x slower, 2 emulated CPUs) the figures are printed, not asserted.
"""

from __future__ import annotations

import json
import os

import can
import numpy as np
import pytest

from tests.test_replay_bus import (
    COMMAND,
    DAEMON_HB,
    SYNC,
    _config,
    mixed_frames,
    run,
    write_log,
)

pytestmark = pytest.mark.vcan

P99_BOUND_S = 1e-3
IN_VM = os.environ.get("HIL_IN_VM") == "1"


def _receiver(channel: str) -> can.BusABC:
    ids = (SYNC, COMMAND, DAEMON_HB)
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
    return can.Bus(interface="socketcan", channel=channel, can_filters=filters)


def _drain(bus: can.BusABC, wait_s: float = 0.5) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=wait_s)) is not None:
        out.append(m)
        wait_s = 0.2
    return out


def test_frames_arrive_with_their_recorded_gaps(vcan_channel, tmp_path, capsys) -> None:
    frames = [f for f in mixed_frames(200, seed=5) if f[2] in (SYNC, COMMAND, DAEMON_HB)]
    log = write_log(tmp_path / "v.mcap", frames, config=_config())
    rx = _receiver(vcan_channel)
    try:
        argv = ["--bus", f"socketcan:{vcan_channel}", "--ids", "SYNC,COMMAND,DAEMON_HEARTBEAT"]
        code = run(log, *argv, "--force", "--json", "-q")
        out = json.loads(capsys.readouterr().out)
        got = _drain(rx)
    finally:
        rx.shutdown()
    assert code == 0, out
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(i, d) for _, _, i, d in frames]
    logged_s = (np.array([t for _, t, _, _ in frames]) - frames[0][1]) / 1e9
    arrival_s = np.array([m.timestamp for m in got]) - got[0].timestamp
    offset = arrival_s - logged_s
    error = np.abs(offset - np.median(offset))
    p99, worst = np.percentile(error, 99), error.max()
    gap_error = np.abs(np.diff(arrival_s) - np.diff(logged_s))
    with capsys.disabled():
        print(
            f"\nreplay --bus on {vcan_channel}{' (VM)' if IN_VM else ''}: {len(got)} frames, "
            f"arrival error vs the log p99 {p99 * 1e6:.0f} us, max {worst * 1e6:.0f} us; gap "
            f"error median {np.median(gap_error) * 1e6:.0f} us; sender's own timing error "
            f"{out['timing_error_us']} us, late {out['late_frames']}"
        )
    if not IN_VM:
        assert p99 < P99_BOUND_S, (p99, worst)


def test_a_command_replay_without_force_is_refused(vcan_channel, tmp_path, capsys) -> None:
    log = write_log(tmp_path / "c.mcap", mixed_frames(20), config=_config())
    rx = _receiver(vcan_channel)
    try:
        code = run(log, "--bus", f"socketcan:{vcan_channel}", "--ids", "COMMAND")
        err = capsys.readouterr().err
        got = _drain(rx, 0.3)
    finally:
        rx.shutdown()
    assert code == 2 and "COMMAND: it drives the rig's motor" in err, err
    assert got == []
