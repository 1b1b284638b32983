"""drivers.inprocess: the lockstep transport keeps python-can's virtual-bus contract."""

from __future__ import annotations

import threading
import time

import can
import pytest

from drivers.inprocess import in_process_pair
from drivers.protocol import ENCODER, SYNC, Protocol


def test_frames_arrive_at_the_other_end_in_order_as_copies() -> None:
    a, b = in_process_pair("t")
    proto = Protocol()
    sent = [proto.message(SYNC, {"seq": i}) for i in range(5)]
    for m in sent:
        a.send(m)
    assert a.recv(0.0) is None  # nothing comes back to the sender
    got = [b.recv(0.0) for _ in sent]
    assert b.recv(0.0) is None
    for m, g in zip(sent, got, strict=True):
        assert g is not m and g.equals(m, timestamp_delta=None, check_channel=False)
        assert bytes(g.data) == bytes(m.data)
    sent[0].data[0] ^= 0xFF  # the sender's buffer changing later changes nothing received
    assert got[0].data[0] != sent[0].data[0]
    b.send(sent[1])
    assert a.recv(0.0).equals(sent[1], timestamp_delta=None, check_channel=False)
    a.shutdown()
    b.shutdown()


def test_filters_apply_and_a_waiting_recv_wakes_on_a_frame() -> None:
    a, b = in_process_pair("t")
    proto = Protocol()
    b.set_filters(proto.filters([ENCODER]))
    a.send(proto.message(SYNC, {"seq": 1}))  # filtered out at b
    assert b.recv(0.0) is None
    enc = Protocol().codecs[ENCODER]
    values = {f.name: 0 for f in enc.fields}
    timer = threading.Timer(0.05, lambda: a.send(proto.message(ENCODER, values)))
    t0 = time.monotonic()
    timer.start()
    got = b.recv(5.0)
    assert got is not None and got.arbitration_id == proto.ids[ENCODER]
    assert time.monotonic() - t0 < 4.0  # woken by the frame, not by the timeout
    assert b.recv(0.02) is None  # an empty wait ends at its timeout
    a.shutdown()
    b.shutdown()


def test_a_closed_end_raises_a_can_error() -> None:
    a, b = in_process_pair("t")
    a.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(Protocol().message(SYNC, {"seq": 0}))
    b.shutdown()
