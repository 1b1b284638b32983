"""The hand-off batch (hil.mcapio.handoff): whenever it carries a batch, the writer's JSON of
each record is byte for byte ``schemas.encode``'s (itself tested against a reference in
tests/test_log_encode.py), log times of None become the batch's "now", and a NaN/inf is
never carried (it would arrive as a None and be dropped): the exact path takes it."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.mcapio import handoff, schemas
from hil.mcapio.ring import Ring, create_memfd

KEYS = st.sampled_from(["a", "b", "channel", "null", "x"])
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["", "null", "a:null", 'q"uote', "é"]),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(KEYS, inner, max_size=3)),
    max_leaves=6,
)
RECORDS = st.dictionaries(KEYS, VALUES, max_size=5)
ITEMS = st.tuples(
    st.sampled_from(["/hil/cycle", "/can/tx"]),
    RECORDS,
    st.one_of(st.none(), st.integers(0, 2**63 - 1)),
)
NOW = 1_797_595_586_000_000_000


def _has_nonfinite(v: object) -> bool:
    if isinstance(v, float):
        return not math.isfinite(v)
    if isinstance(v, dict):
        return any(_has_nonfinite(x) for x in v.values())
    if isinstance(v, list | tuple):
        return any(_has_nonfinite(x) for x in v)
    return False


def _check(items: list) -> bool:
    """True when the batch path carried ``items``; asserts it carried them exactly."""
    data = handoff.encode_batch(items, NOW)
    if data is None:
        return False
    assert not any(_has_nonfinite(r) for _, r, _ in items), "a NaN/inf went through JSON"
    want = [(tp, NOW if t is None else t, schemas.encode(r)) for tp, r, t in items]
    assert handoff.decode_batch(data) == want
    assert handoff._parse(data) == want  # the full parse, the cut's fallback, on its own
    try:
        split = handoff._split(data)
    except ValueError:  # a key with an escaped quote next to a None: the full parse's
        return True
    assert split == want
    return True


@settings(max_examples=400, deadline=None)
@given(st.lists(st.lists(ITEMS, min_size=1, max_size=4), min_size=1, max_size=4))
def test_batches_carry_exactly_what_encode_writes(batches: list[list]) -> None:
    for items in batches:  # one after the other: the guess of None positions moves
        _check(items)


def test_the_guess_never_hides_a_nan() -> None:
    tx = ("/can/tx", {"channel": None, "timestamp_s": 1.5}, 7)
    assert _check([tx, tx])  # the guess now: the two channels
    for rec in (
        {"channel": None, "timestamp_s": math.nan},
        {"channel": math.inf, "b": None},
        {"channel": None, "x": {"channel": -math.inf}},
        {"channel": None, "x": [math.nan]},
        {"channel": None, "s": "null"},  # a null inside a string: the exact path too
    ):
        assert handoff.encode_batch([tx, ("/can/tx", rec, 7)], NOW) is None, rec
        assert handoff.encode_batch([("/can/tx", rec, 7), tx], NOW) is None, rec


def test_the_cycle_mix_and_numpy_values_take_the_batch() -> None:
    cycle = {"seq": 3, "t_encoder_ns": None, "command_raw": np.float64(0.1), "ok": np.bool_(True)}
    frame = {"data": [1, 2, 255], "channel": None, "timestamp_s": 0.003}
    items = [("/can/tx", frame, None), ("/hil/cycle", cycle, None), ("/can/rx", frame, 5)]
    assert _check(items)
    assert _check(items)  # the same positions again: the guess holds
    assert handoff._split(handoff.encode_batch(items, NOW))  # the cut, not the full parse
    assert handoff.encode_batch([("/x", {"big": 2**64}, 1)], NOW) is None


def test_the_ring_tells_a_batch_from_a_pickled_frame() -> None:
    fd = create_memfd(1 << 16)
    producer, consumer = Ring(fd, 1 << 16, 100), Ring(fd, 1 << 16, 100)
    items = [("/hil/cycle", {"seq": 1, "w": 0.5, "t": None}, 9), ("/can/tx", {"a": 1}, None)]
    assert producer.push(handoff.encode_batch(items, NOW), 2)
    assert producer.put_many([("/x", 1, {"y": math.nan})])  # pickled: any object
    got: list = []
    assert consumer.drain_frames(got.append) == 3
    assert got[0] == [("/hil/cycle", 9, b'{"seq":1,"w":0.5}'), ("/can/tx", NOW, b'{"a":1}')]
    assert got[1][0][:2] == ("/x", 1) and math.isnan(got[1][0][2]["y"])


def test_a_record_holding_the_separator_is_parsed_in_full() -> None:
    items = [("/a", {"x": [["s"], ["t"]]}, 1), ("/b", {"y": 2}, 2)]
    data = handoff.encode_batch(items, NOW)
    assert data is not None and data.count(handoff._SEP) == 2  # one more than the items'
    assert handoff.decode_batch(data) == [("/a", 1, b'{"x":[["s"],["t"]]}'), ("/b", 2, b'{"y":2}')]


def test_a_batch_of_messages_reads_back_in_order_with_sequences_per_topic(tmp_path) -> None:
    """McapFile.write_encoded_many (one loop for channel, sequence, pack and index), read back
    with the mcap library's own reader; a batch with a bad log time writes nothing."""
    import struct

    import pytest
    from mcap.reader import make_reader

    from hil.mcapio.filewriter import McapFile

    path = tmp_path / "batch.mcap"
    topics = ["/a", "/b", "/a", "/a", "/b"]
    with open(path, "wb") as f:
        mf = McapFile(f, compression="zstd")
        for k in range(3):
            mf.write_encoded_many(
                [(tp, 10 * k + i, b'{"i":%d}' % i) for i, tp in enumerate(topics)]
            )
        with pytest.raises(struct.error):
            mf.write_encoded_many([("/a", 99, b"{}"), ("/b", -1, b"{}")])
        mf.write_encoded_many([("/b", 40, b"{}")])
        mf.finish()
    with open(path, "rb") as f:
        got = [(c.topic, m.log_time, m.sequence) for _, c, m in make_reader(f).iter_messages()]
    want, seqs = [], {"/a": 0, "/b": 0}
    for k in range(3):
        for i, tp in enumerate(topics):
            want.append((tp, 10 * k + i, seqs[tp]))
            seqs[tp] += 1
    want.append(("/b", 40, seqs["/b"]))
    assert sorted(got, key=lambda x: (x[1], x[0])) == sorted(want, key=lambda x: (x[1], x[0]))
    assert mf.counts == {"/a": 9, "/b": 7}
