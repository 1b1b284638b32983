"""Bus opening and the RigBus wrapper on python-can's virtual bus.

vcan (and the virtual bus) have no arbitration, ACK, error frames or bus-off: those paths are
covered here with synthetic SocketCAN error frames, and ENOBUFS with a bus whose send fails
the way python-can's SocketCAN send does. Kernel filters and SO_RXQ_OVFL are in tests/vcan.
"""

from __future__ import annotations

import argparse
import errno
import uuid

import can
import pytest

from drivers import bus as busmod
from drivers.bus import BusLost, BusOpenError, RigBus, bus_kwargs_from, decode_error_frame, open_bus
from drivers.protocol import RIG_RX, Protocol

PROTO = Protocol()


def _channel() -> str:
    return f"t-{uuid.uuid4().hex}"


def _error_frame(cls: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False, data=data)


def test_config_values_are_overridden_by_the_cli_namespace() -> None:
    ns = argparse.Namespace(channel="cli0", bus_kwargs={"preserve_timestamps": True})
    kw = bus_kwargs_from(
        interface="virtual", channel="cfg0", bitrate=500000, context="lab", namespace=ns
    )
    assert kw == {
        "interface": "virtual",
        "channel": "cli0",
        "bitrate": 500000,
        "config_context": "lab",
        "preserve_timestamps": True,
    }
    assert bus_kwargs_from() == {}


def test_environment_chooses_the_bus_when_nothing_else_does(monkeypatch) -> None:
    chan = _channel()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", chan)
    bus = open_bus(**bus_kwargs_from())
    try:
        assert chan in bus.channel_info
    finally:
        bus.shutdown()


def test_unknown_interface_is_a_clear_error() -> None:
    with pytest.raises(BusOpenError, match="nosuchbus"):
        open_bus(interface="nosuchbus", channel="x")


def test_data_frames_pass_filters_and_are_counted() -> None:
    chan = _channel()
    peer = can.Bus(interface="virtual", channel=chan)
    rig = RigBus(can.Bus(interface="virtual", channel=chan), can_filters=PROTO.filters(RIG_RX))
    try:
        peer.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"x"))
        peer.send(PROTO.message("SYNC", {"seq": 5}))
        got = rig.recv(1.0)
        assert got is not None and got.arbitration_id == PROTO.ids["SYNC"]
        assert rig.recv(0.01) is None
        assert rig.send(PROTO.message("HEARTBEAT", {"state": 0, "boot_counter": 1}))
        assert peer.recv(1.0).arbitration_id == PROTO.ids["HEARTBEAT"]
        assert rig.stats["rx"] == 1 and rig.stats["tx"] == 1
    finally:
        rig.shutdown()
        peer.shutdown()


@pytest.mark.parametrize(
    "filters",
    [
        PROTO.filters(RIG_RX),  # exact standard ids: the one-set-lookup path
        [
            {"can_id": 0x100, "can_mask": 0x700},
            {"can_id": 0x1ABCDE, "can_mask": 0x1FFFFFFF, "extended": True},
        ],
    ],
    ids=["exact-standard", "masked-and-extended"],
)
def test_software_filters_pass_what_python_cans_own_filters_pass(filters) -> None:
    """RigBus filters in software off SocketCAN; whatever path it takes, a random stream of
    standard and extended frames (ids chosen to hit the filters' ids, their extended twins,
    masked neighbours and the rest) passes exactly as through python-can's own filters
    (read with a timeout: python-can's own poll stops at the first frame its filters reject)."""
    import random

    rng = random.Random(7)
    targets = [f["can_id"] for f in filters]
    frames = []
    for _ in range(3000):
        extended = rng.random() < 0.3
        ident = rng.choice(
            [
                rng.choice(targets),
                rng.choice(targets) ^ rng.randrange(1, 0x800),
                rng.randrange(0x800),
            ]
        )
        ident &= 0x1FFFFFFF if extended else 0x7FF
        frames.append(can.Message(arbitration_id=ident, is_extended_id=extended, data=b"\x01"))
    chan = _channel()
    peer = can.Bus(interface="virtual", channel=chan)
    rig = RigBus(can.Bus(interface="virtual", channel=chan), can_filters=filters)
    reference = can.Bus(interface="virtual", channel=chan, can_filters=filters)
    try:
        for f in frames:
            peer.send(f)
        got = [(m.arbitration_id, m.is_extended_id) for m in iter(lambda: rig.recv(0.0), None)]
        want = [
            (m.arbitration_id, m.is_extended_id) for m in iter(lambda: reference.recv(0.5), None)
        ]
        assert got == want and 0 < len(want) < len(frames)
        assert rig.stats["rx"] == len(want) and rig.stats["foreign"] == len(frames) - len(want)
    finally:
        for b in (rig, peer, reference):
            b.shutdown()


@pytest.mark.parametrize(
    "cls,data,kinds",
    [
        (busmod.CAN_ERR_BUSOFF, bytes(8), ["bus_off"]),
        (busmod.CAN_ERR_RESTARTED, bytes(8), ["restarted"]),
        (
            busmod.CAN_ERR_CRTL,
            bytes([0, busmod.CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0]),
            ["error_passive"],
        ),
        (
            busmod.CAN_ERR_CRTL,
            bytes([0, busmod.CAN_ERR_CRTL_RX_WARNING, 0, 0, 0, 0, 0, 0]),
            ["error_warning"],
        ),
        (busmod.CAN_ERR_ACK | busmod.CAN_ERR_BUSERROR, bytes(8), ["no_ack", "bus_error"]),
        (0, bytes(8), ["unspecified_error"]),
    ],
)
def test_error_frames_decode(cls: int, data: bytes, kinds: list[str]) -> None:
    assert decode_error_frame(_error_frame(cls, data)) == kinds


def test_error_frames_become_events_and_bus_off_is_a_lost_bus() -> None:
    chan = _channel()
    peer = can.Bus(interface="virtual", channel=chan)
    rig = RigBus(can.Bus(interface="virtual", channel=chan))
    try:
        peer.send(
            _error_frame(busmod.CAN_ERR_CRTL, bytes([0, busmod.CAN_ERR_CRTL_RX_PASSIVE]) + bytes(6))
        )
        peer.send(PROTO.message("SYNC", {"seq": 1}))
        msg = rig.recv(1.0)  # the error frame is consumed and counted, the SYNC returned
        assert msg is not None and not msg.is_error_frame
        assert rig.stats["error_passive"] == 1 and rig.stats["error_frames"] == 1
        peer.send(_error_frame(busmod.CAN_ERR_BUSOFF))
        with pytest.raises(BusLost) as info:
            rig.recv(1.0)
        assert info.value.reason == "bus_off"
        peer.send(_error_frame(busmod.CAN_ERR_RESTARTED))
        peer.send(PROTO.message("SYNC", {"seq": 2}))
        assert rig.recv(1.0) is not None  # usable again after the controller restarted
        assert [e.kind for e in rig.events] == ["error_passive", "bus_off", "restarted"]
    finally:
        rig.shutdown()
        peer.shutdown()


class _FailingSendBus(can.BusABC):
    """Raises from send exactly as python-can's SocketCAN send does for a given errno."""

    def __init__(self, code: int):
        self.code = code
        super().__init__(channel="synthetic")

    def send(self, msg, timeout=None):
        raise can.CanOperationError(f"Failed to transmit: {errno.errorcode[self.code]}", self.code)

    def _recv_internal(self, timeout):
        raise can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)


def test_enobufs_is_counted_and_a_down_interface_is_lost() -> None:
    rig = RigBus(_FailingSendBus(errno.ENOBUFS))
    assert rig.send(PROTO.message("SYNC", {"seq": 1})) is False
    assert rig.stats["tx_enobufs"] == 1
    with pytest.raises(BusLost) as info:
        rig.recv(0.01)
    assert info.value.reason == "interface_down"
    down = RigBus(_FailingSendBus(errno.ENETDOWN))
    with pytest.raises(BusLost):
        down.send(PROTO.message("SYNC", {"seq": 1}))
