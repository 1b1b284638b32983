"""RigBus on a real SocketCAN socket: kernel filters, SO_RXQ_OVFL drop counting, timestamps."""

from __future__ import annotations

import time

import can
import pytest

from drivers.bus import RigBus
from drivers.protocol import DAEMON_RX, RIG_RX, Protocol

pytestmark = pytest.mark.vcan
PROTO = Protocol()


def test_kernel_filters_pass_only_our_ids(vcan_channel: str) -> None:
    rig = RigBus(
        can.Bus(interface="socketcan", channel=vcan_channel), can_filters=PROTO.filters(RIG_RX)
    )
    peer = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        assert rig.kernel_filtered and rig.kernel_drop_counter
        for frame_id in (0x080, 0x181, PROTO.ids["ENCODER"], 0x7FF):
            peer.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=b"\x00"))
        peer.send(
            can.Message(arbitration_id=PROTO.ids["SYNC"], is_extended_id=True, data=b"\x00\x00")
        )
        before = time.time()
        peer.send(PROTO.message("SYNC", {"seq": 9}))
        got = rig.recv(10.0)
        assert (
            got is not None and got.arbitration_id == PROTO.ids["SYNC"] and not got.is_extended_id
        )
        assert bytes(got.data) == PROTO.encode("SYNC", {"seq": 9})
        # kernel receive timestamp (CLOCK_REALTIME), taken after the send started
        assert before - 1.0 <= got.timestamp <= time.time() + 1.0
        assert rig.recv(0.2) is None  # everything else was filtered in the kernel
        assert rig.stats["rx"] == 1
    finally:
        rig.shutdown()
        peer.shutdown()


def test_kernel_receive_drops_are_counted(vcan_channel: str) -> None:
    # a tiny receive buffer (the kernel rounds it up to its minimum) that nobody reads
    rig = RigBus(
        can.Bus(interface="socketcan", channel=vcan_channel),
        can_filters=PROTO.filters(DAEMON_RX),
        receive_buffer_bytes=1,
    )
    peer = can.Bus(interface="socketcan", channel=vcan_channel)
    n = 3000
    try:
        for k in range(n):
            peer.send(PROTO.message("EMCY", {"code": k % 65536}))
        received = 0
        while rig.recv(1.0) is not None:
            received += 1
        assert received < n, f"receive buffer {rig.receive_buffer_bytes} B held all {n} frames"
        # the kernel reports the socket's drop count on frames queued after the drops
        peer.send(PROTO.message("EMCY", {"code": 0}))
        assert rig.recv(10.0) is not None
        received += 1
        drops = rig.stats["rx_kernel_drops"]
        assert drops > 0
        assert received + drops == n + 1
        assert any(e.kind == "rx_kernel_drops" for e in rig.events)
    finally:
        rig.shutdown()
        peer.shutdown()
