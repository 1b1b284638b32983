"""A separate process for the transport test: `send N CHANNEL` or `receive N CHANNEL`.

The receiver opens python-can's socketcan bus, raises its receive buffer (SO_RCVBUFFORCE) and
enables SO_RXQ_OVFL, then reads the bus's own socket with recvmsg so the kernel's drop
counter arrives with every frame (python-can's recv() accepts only the timestamp cmsg).
Prints one JSON line with what it saw.
"""

from __future__ import annotations

import json
import select
import socket
import struct
import sys
import time

import can
from can.interfaces.socketcan.socketcan import dissect_can_frame

SO_RXQ_OVFL = 40
SO_RCVBUFFORCE = 33
FRAME_ID = 0x321
CAN_MTU = 16


def send(n: int, channel: str) -> dict:
    """Send n frames carrying seq (u32), paced 100 per millisecond."""
    bus = can.Bus(interface="socketcan", channel=channel)
    enobufs = 0
    t0 = time.monotonic()
    try:
        for seq in range(n):
            msg = can.Message(
                arbitration_id=FRAME_ID, is_extended_id=False, data=struct.pack("<I", seq)
            )
            while True:
                try:
                    bus.send(msg)
                    break
                except can.CanOperationError:
                    enobufs += 1
                    time.sleep(0.0005)
            if seq % 100 == 99:
                deadline = t0 + (seq + 1) / 100 * 1e-3
                delay = deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    finally:
        bus.shutdown()
    return {"sent": n, "send_retries": enobufs, "elapsed_s": time.monotonic() - t0}


def receive(
    n: int, channel: str, first_timeout_s: float = 300.0, idle_timeout_s: float = 10.0
) -> dict:
    """Wait long for the first frame (the sender's start-up is slow in the VM), then briefly."""
    bus = can.Bus(
        interface="socketcan",
        channel=channel,
        can_filters=[{"can_id": FRAME_ID, "can_mask": 0x7FF}],
    )
    sock: socket.socket = bus.socket
    assert sock.family == socket.AF_CAN
    sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 8 * 1024 * 1024)
    sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
    rcvbuf = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    print("READY", flush=True)
    seqs: list[int] = []
    drops = 0
    anc = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
    try:
        while len(seqs) < n:
            ready, _, _ = select.select([sock], [], [], idle_timeout_s if seqs else first_timeout_s)
            if not ready:
                break
            frame, ancdata, _flags, _addr = sock.recvmsg(CAN_MTU, anc)
            for level, kind, data in ancdata:
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                    drops = struct.unpack("<I", data[:4])[0]
            can_id, _dlc, _flags, data = dissect_can_frame(frame)
            if can_id & 0x7FF == FRAME_ID:
                seqs.append(struct.unpack("<I", data[:4])[0])
    finally:
        bus.shutdown()
    in_order = all(b == a + 1 for a, b in zip(seqs, seqs[1:], strict=False))
    return {
        "received": len(seqs),
        "unique": len(set(seqs)),
        "in_order": in_order and (not seqs or seqs[0] == 0),
        "kernel_drops": drops,
        "rcvbuf_bytes": rcvbuf,
        "first": seqs[:1],
        "last": seqs[-1:],
    }


if __name__ == "__main__":
    role, count, chan = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    result = send(count, chan) if role == "send" else receive(count, chan)
    print(json.dumps(result), flush=True)
