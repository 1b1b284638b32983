"""Real SocketCAN: AF_CAN really in use, and 10 000 frames between two processes, none lost."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import can

PEER = str(Path(__file__).with_name("peer_transport.py"))
N_FRAMES = 10_000


def test_af_can_really_in_use(vcan_channel: str) -> None:
    bus = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        assert type(bus).__name__ == "SocketcanBus"
        assert bus.socket.family == socket.AF_CAN
        assert bus.socket.type == socket.SOCK_RAW
        # loopback to a second socket on the same interface proves frames cross the kernel
        other = can.Bus(interface="socketcan", channel=vcan_channel)
        try:
            bus.send(can.Message(arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False))
            got = other.recv(timeout=5.0)
        finally:
            other.shutdown()
        assert got is not None and got.arbitration_id == 0x7AB and bytes(got.data) == b"\x01\x02"
        assert got.channel == vcan_channel or got.channel is None
    finally:
        bus.shutdown()


def test_ten_thousand_frames_two_processes_in_order_no_drops(vcan_channel: str) -> None:
    rx = subprocess.Popen(
        [sys.executable, PEER, "receive", str(N_FRAMES), vcan_channel],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert rx.stdout is not None
        assert rx.stdout.readline().strip() == "READY"
        tx = subprocess.run(
            [sys.executable, PEER, "send", str(N_FRAMES), vcan_channel],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert tx.returncode == 0, tx.stderr
        sent = json.loads(tx.stdout.strip().splitlines()[-1])
        out, _ = rx.communicate(timeout=300)
    finally:
        if rx.poll() is None:
            rx.kill()
    assert rx.returncode == 0
    got = json.loads(out.strip().splitlines()[-1])
    print(f"sender: {sent}; receiver: {got}")
    assert got["kernel_drops"] == 0, f"kernel dropped {got['kernel_drops']} frames (SO_RXQ_OVFL)"
    assert got["received"] == N_FRAMES
    assert got["unique"] == N_FRAMES
    assert got["in_order"]
