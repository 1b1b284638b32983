"""`python -m can.logger -f x.mcap` and `python -m can.player x.mcap` on a real vcan0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.vcan

N = 120


def sent_frames() -> list[can.Message]:
    out = []
    for i in range(N):
        if i % 50 == 7:
            out.append(
                can.Message(
                    arbitration_id=0x7F0, is_remote_frame=True, dlc=i % 9, is_extended_id=False
                )
            )
        elif i % 2:
            out.append(
                can.Message(
                    arbitration_id=0x18FF0000 | i,
                    data=bytes([i % 256] * (i % 9)),
                    is_extended_id=True,
                )
            )
        else:
            out.append(
                can.Message(
                    arbitration_id=0x120 + i % 16,
                    data=i.to_bytes(4, "little"),
                    is_extended_id=False,
                )
            )
    return out


def key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data))


def _default_stop_signals() -> None:
    """In a child before exec: SIGINT/SIGTERM at their defaults, unblocked (a suite run in the
    background, ``make test &`` or nohup, ignores SIGINT, and exec keeps SIG_IGN)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def test_can_logger_then_can_player_frames_equal(vcan_channel: str, tmp_path: Path) -> None:
    path = tmp_path / "vcan.mcap"
    frames = sent_frames()
    logger = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "can.logger",
            "-i",
            "socketcan",
            "-c",
            vcan_channel,
            "-f",
            str(path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(),
        preexec_fn=_default_stop_signals,  # can.logger stops on KeyboardInterrupt: SIGINT at its default
    )
    try:
        # the .mcap writer puts the header on disk when it opens: then the logger is listening
        deadline = time.monotonic() + 120
        while not (path.exists() and path.stat().st_size > 0):
            if logger.poll() is not None or time.monotonic() > deadline:
                pytest.fail("can.logger did not start:\n" + logger.communicate(timeout=10)[0])
            time.sleep(0.05)
        with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
            for m in frames:
                bus.send(m)
                time.sleep(0.0005)  # vcan has no flow control: pace the burst
        time.sleep(1.0)  # let the logger take the last frames off its socket
    finally:
        logger.send_signal(signal.SIGINT)  # can.logger stops (and finishes the file) on Ctrl-C
        out, _ = logger.communicate(timeout=60)
    assert logger.returncode == 0, out

    logged = list(can.LogReader(str(path)))
    assert [key(m) for m in logged] == [key(m) for m in frames]
    # python-can marks frames from another socket of this host as is_rx=False (the kernel's
    # MSG_DONTROUTE), so on vcan they land on /can/tx; both topics are played back.

    with can.Bus(interface="socketcan", channel=vcan_channel) as rx:
        player = subprocess.run(
            [sys.executable, "-m", "can.player", "-i", "socketcan", "-c", vcan_channel]
            + ["--ignore-timestamps", str(path)],
            capture_output=True,
            text=True,
            timeout=120,
            env=_env(),
        )
        assert player.returncode == 0, player.stdout + player.stderr
        played = []
        while len(played) < N:
            m = rx.recv(timeout=2.0)
            if m is None:
                break
            played.append(m)
    assert [key(m) for m in played] == [key(m) for m in frames]
