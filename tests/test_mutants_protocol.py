"""Tests for mutants of drivers/protocol.py that tests/test_drivers_protocol.py let survive.

Found by `make mutation` (docs/testing.md). mutmut runs, for each mutant, only the tests that
called the mutated function while they ran; a Protocol built at import time (a module-level
constant) is built by the clean code, so every test here builds its own. Expected values come
from cantools (an independent codec of the same DBC) or from the DBC text, never from the code
under test.
"""

from __future__ import annotations

import math
import random
import struct
from types import SimpleNamespace

import can
import cantools
import pytest

from drivers.protocol import (
    DAEMON_RX,
    DEFAULT_DBC,
    RIG_RX,
    FrameCodec,
    FrameDecoder,
    Protocol,
    validate_address,
)

DBC_TEXT = DEFAULT_DBC.read_text(encoding="cp1252")

# Signals the shipped DBC does not have but the codec supports: scale and offset, a 64-bit
# float with a range, signed fields that are not byte-aligned, a float without a range.
SYNTH_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 SCALED: 8 A
 SG_ temp : 0|12@1- (0.5,-10) [-1034|1013.5] "" B
 SG_ speed : 12|10@1+ (0.25,0) [0|255.75] "" B
 SG_ offs : 22|10@1+ (1,5) [5|1028] "" B
 SG_ small : 32|5@1- (1,0) [-16|15] "" B
 SG_ f32 : 37|27@1+ (1,0) [0|134217727] "" B
BO_ 101 DOUBLE: 8 A
 SG_ x : 0|64@1- (1,0) [-100|100] "" B
BO_ 102 FLOAT: 4 A
 SG_ y : 0|32@1- (1,0) [0|0] "" B
SIG_VALTYPE_ 101 x : 2;
SIG_VALTYPE_ 102 y : 1;
"""
SYNTH = cantools.database.load_string(SYNTH_DBC, database_format="dbc", strict=True)


def _edges(signal) -> list:
    """Each signal's range ends, zero (where in range), one step in from each end."""
    if signal.is_float:
        lo = signal.minimum if signal.minimum is not None else -1e30
        hi = signal.maximum if signal.maximum is not None else 1e30
        return [lo, hi, 0.0, 0.5 * (lo + hi), -1.5 if lo < -1.5 else lo]
    scale, offset = signal.scale, signal.offset
    raw_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
    raw_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    phys = [r * scale + offset for r in (raw_lo, raw_hi, raw_lo + 1, raw_hi - 1)]
    if signal.minimum is not None:
        phys = [max(signal.minimum, min(signal.maximum, p)) for p in phys]
    out = [type(scale)(p) if scale != 1 or offset != 0 else int(p) for p in phys]
    return out


def _value_sets(message) -> list[dict]:
    columns = {s.name: _edges(s) for s in message.signals}
    n = max(len(v) for v in columns.values())
    return [{k: v[i % len(v)] for k, v in columns.items()} for i in range(n)]


def _close(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        math.isclose(a[k], b[k], rel_tol=1e-12, abs_tol=1e-12) for k in a
    )


@pytest.mark.parametrize("db_name", ["rig", "synthetic"])
def test_fresh_codecs_encode_and_decode_like_cantools(db_name) -> None:
    db = SYNTH if db_name == "synthetic" else cantools.database.load_string(DBC_TEXT)
    codecs = {m.name: FrameCodec.from_cantools(m) for m in db.messages}
    if db_name == "rig":
        assert {n: c.frame_id for n, c in Protocol().codecs.items()} == {
            m.name: m.frame_id for m in db.messages
        }
    rng = random.Random(20261215)
    for message in db.messages:
        codec = codecs[message.name]
        assert codec.name == message.name and codec.length == message.length
        assert codec.frame_id == message.frame_id
        assert codec.signal_names == tuple(s.name for s in message.signals)
        for values in _value_sets(message):
            ours = codec.encode(values)
            assert ours == message.encode(values, strict=True, scaling=True), values
            assert _close(codec.decode(ours), message.decode(ours, decode_choices=False))
        for _ in range(200):
            raw = rng.randbytes(message.length)
            expected = message.decode(raw, decode_choices=False, allow_truncated=False)
            got = codec.decode(raw)
            assert got.keys() == expected.keys()
            for k in got:
                x, y = got[k], expected[k]
                assert (math.isnan(x) and math.isnan(y)) or x == y, (message.name, k, raw)


def test_fresh_protocol_round_trips_like_cantools() -> None:
    proto = Protocol()
    db = cantools.database.load_string(DBC_TEXT)
    for message in db.messages:
        for values in _value_sets(message):
            assert proto.encode(message.name, values) == message.encode(values, strict=True)


def test_encode_refuses_out_of_range_and_non_integers_by_name() -> None:
    codecs = {m.name: FrameCodec.from_cantools(m) for m in SYNTH.messages}
    ok = {"temp": 0.0, "speed": 0.0, "offs": 5, "small": 0, "f32": 0}
    # offs has offset 5: the message gives the raw value, physical - 5
    with pytest.raises(ValueError, match=rf"SCALED\.offs = {1029 - 5}: outside \[5, 1028\]"):
        codecs["SCALED"].encode({**ok, "offs": 1029})
    with pytest.raises(ValueError, match=rf"SCALED\.offs = {4 - 5}: outside"):
        codecs["SCALED"].encode({**ok, "offs": 4})
    assert codecs["SCALED"].encode({**ok, "offs": 1028}) == SYNTH.get_message_by_name(
        "SCALED"
    ).encode({**ok, "offs": 1028})
    with pytest.raises(ValueError, match=r"SCALED\.small = 2\.5: needs an integer"):
        codecs["SCALED"].encode({**ok, "small": 2.5})
    # an integral float is taken as that integer
    as_float = codecs["SCALED"].encode({**ok, "small": -3.0})
    assert as_float == codecs["SCALED"].encode({**ok, "small": -3})
    for v in (100.0000001, -100.0000001, math.nan):
        with pytest.raises(ValueError, match=r"DOUBLE\.x = .*: outside the DBC range"):
            codecs["DOUBLE"].encode({"x": v})
    for v in (100.0, -100.0):
        assert codecs["DOUBLE"].encode({"x": v}) == struct.pack("<d", v)


def test_signals_without_a_range_are_unbounded() -> None:
    sig = cantools.database.Signal("n", 0, 8, is_signed=True)
    fl = cantools.database.Signal("f", 8, 32, is_signed=True, conversion=None)
    fl.is_float = True
    assert sig.minimum is None and sig.maximum is None
    codec = FrameCodec.from_cantools(cantools.database.Message(0x1, "FREE", 5, [sig, fl]))
    for n in (-128, -1, 0, 127):
        for f in (-1e38, 0.0, 1e38):
            data = codec.encode({"n": n, "f": f})
            assert data == struct.pack("<bf", n, f)
            assert codec.decode(data) == {"n": n, "f": struct.unpack("<f", struct.pack("<f", f))[0]}


def test_codec_refuses_layouts_it_cannot_do() -> None:
    big = cantools.database.Signal("b", 7, 8, byte_order="big_endian")
    with pytest.raises(ValueError, match=r"BIG\.b: hot-path codec needs plain little-endian"):
        FrameCodec.from_cantools(cantools.database.Message(0x1, "BIG", 1, [big]))
    mux = cantools.database.Signal("m", 0, 4, is_multiplexer=True)
    muxed = cantools.database.Signal("v", 4, 4, multiplexer_ids=[1], multiplexer_signal="m")
    for signals in ([mux], [mux, muxed]):
        with pytest.raises(ValueError, match="little-endian"):
            FrameCodec.from_cantools(cantools.database.Message(0x1, "MUX", 1, signals))
    half = cantools.database.Signal("h", 0, 16)
    half.is_float = True
    with pytest.raises(ValueError, match=r"HALF\.h: float signals are 32 or 64 bits"):
        FrameCodec.from_cantools(cantools.database.Message(0x1, "HALF", 2, [half]))


@pytest.mark.parametrize("node", [1, 15])
@pytest.mark.parametrize("base", [0, 0x6A0])
def test_address_range_ends_are_accepted(node, base) -> None:
    validate_address(node, base)
    p = Protocol(node_id=node, id_base=base)
    assert (p.node_id, p.id_base) == (node, base)


@pytest.mark.parametrize(
    "node,base,message",
    [
        (0, 0x100, "node id 0 must be in 1..15"),
        (16, 0x100, "node id 16 must be in 1..15"),
        (1.0, 0x100, "node id 1.0 must be an integer 1..15"),
        ("1", 0x100, "node id '1' must be an integer 1..15"),
        (True, 0x100, "node id True must be an integer"),
        (1, -1, "id base -0x1 must be in 0x0..0x6a0"),
        (1, 0x6A1, "id base 0x6a1 must be in 0x0..0x6a0"),
        (1, "0x100", "id base '0x100' must be an integer 0..0x6a0"),
        (1, True, "id base True must be an integer"),
        (1, 256.0, "id base 256.0 must be an integer"),
    ],
)
def test_bad_addresses_are_refused_with_the_reason(node, base, message) -> None:
    with pytest.raises(ValueError) as err:
        validate_address(node, base)
    assert str(err.value).startswith(message)


def test_default_address_and_dbc_given_as_a_string(tmp_path) -> None:
    p = Protocol()
    assert (p.node_id, p.id_base) == (1, 0x100)
    path = tmp_path / "rig.dbc"
    path.write_text(DBC_TEXT, encoding="cp1252")
    q = Protocol(node_id=4, id_base=0x200, dbc_path=str(path))
    db = cantools.database.load_string(DBC_TEXT)
    for m in db.messages:
        addressed = m.dbc.attributes.get("HilNodeAddressed")
        node = 4 if addressed is not None and addressed.value else 0
        assert q.ids[m.name] == m.frame_id - 0x100 + 0x200 + node - (1 if node else 0)


def _edited_dbc(tmp_path, old: str, new: str):
    assert DBC_TEXT.count(old) == 1
    path = tmp_path / "edited.dbc"
    path.write_text(DBC_TEXT.replace(old, new), encoding="cp1252")
    return path


def test_dbc_is_loaded_strictly(tmp_path) -> None:
    # ENCODER.seq moved onto rig_time_us: cantools' strict load refuses overlapping signals
    path = _edited_dbc(tmp_path, " SG_ seq : 48|8@1+", " SG_ seq : 40|8@1+")
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="overlap"):
        Protocol(dbc_path=path)


def test_a_dbc_with_a_narrower_seq_is_refused(tmp_path) -> None:
    path = _edited_dbc(
        tmp_path,
        ' SG_ seq : 0|16@1+ (1,0) [0|65535] "" RIG',
        ' SG_ seq : 0|8@1+ (1,0) [0|255] "" RIG',
    )
    with pytest.raises(ValueError, match=r"SYNC\.seq is not 16 bits"):
        Protocol(dbc_path=path)


def test_message_without_dbc_attributes_is_not_node_addressed() -> None:
    assert Protocol._node_addressed(cantools.database.Message(0x1, "BARE", 1, [])) is False


def test_cycle_time_filters_and_ready_messages() -> None:
    p = Protocol(node_id=3)
    db = cantools.database.load_string(DBC_TEXT)
    for m in db.messages:
        ms = m.dbc.attributes.get("GenMsgCycleTime")
        if ms is not None:
            assert p.cycle_time_s(m.name) == pytest.approx(ms.value * 1e-3, rel=1e-15)
    assert p.cycle_time_s("HEARTBEAT") == pytest.approx(0.1)
    assert p.filters(["SYNC", "COMMAND"]) == [
        {"can_id": p.ids["SYNC"], "can_mask": 0x7FF, "extended": False},
        {"can_id": p.ids["COMMAND"], "can_mask": 0x7FF, "extended": False},
    ]
    values = {
        "count": -5,
        "rig_time_us": 7,
        "seq": 9,
        "enabled": 1,
        "watchdog_tripped": 0,
        "fault": 1,
        "drive_saturated": 0,
        "booted": 1,
        "sync_lost": 0,
    }
    msg = p.message("ENCODER", values)
    assert msg.timestamp == 0.0
    assert msg.arbitration_id == p.ids["ENCODER"] and msg.is_extended_id is False
    assert msg.dlc == 8 and bytes(msg.data) == db.get_message_by_name("ENCODER").encode(values)
    assert p.message("ENCODER", values, timestamp=2.5).timestamp == 2.5


def _frame(p: Protocol, name: str, **kw) -> can.Message:
    codec = p.codecs[name]
    data = kw.pop("data", bytes(codec.length))
    return can.Message(arbitration_id=codec.frame_id, is_extended_id=False, data=data, **kw)


def test_every_drop_is_counted_once_per_frame() -> None:
    p = Protocol()
    dec = FrameDecoder(p, RIG_RX)
    assert dec.protocol is p
    sync = _frame(p, "SYNC")
    for _ in range(2):
        assert dec.decode(_frame(p, "ENCODER")) is None  # not in RIG_RX: foreign
        err = _frame(p, "SYNC", is_error_frame=True)
        assert dec.decode(err) is None  # an error frame on our id: foreign
        ext = can.Message(arbitration_id=p.ids["SYNC"], is_extended_id=True, data=bytes(2))
        assert dec.decode(ext) is None
        assert dec.decode(_frame(p, "SYNC", is_remote_frame=True, data=None, dlc=2)) is None
        assert dec.decode(_frame(p, "SYNC", is_fd=True)) is None
        assert dec.decode(_frame(p, "SYNC", data=bytes(3))) is None
        bad_dlc = _frame(p, "SYNC")
        bad_dlc.dlc = 3
        assert dec.decode(bad_dlc) is None
        bad_mode = bytearray(8)
        bad_mode[6] = 3
        assert dec.decode(_frame(p, "COMMAND", data=bytes(bad_mode))) is None
        broken = SimpleNamespace(
            is_error_frame=False,
            is_extended_id=False,
            arbitration_id=p.ids["SYNC"],
            is_remote_frame=False,
            is_fd=False,
            data=None,
            dlc=2,
        )
        assert dec.decode(broken) is None  # len(None) raises inside: counted, not raised
        assert dec.decode(sync) == ("SYNC", {"seq": 0})
        dec.count("unexpected_seq")
    assert dec.foreign == 6 and dec.accepted == 2
    assert dec.malformed == {
        "remote_frame": 2,
        "fd_frame": 2,
        "wrong_dlc": 4,
        "unknown_mode": 2,
        "undecodable": 2,
        "unexpected_seq": 2,
    }
    assert dec.malformed_total == 14
    raw = FrameDecoder(p, RIG_RX).decode(sync)[1]["seq"]
    assert type(raw) is int  # unscaled raw values stay integers


def test_daemon_side_accepts_every_value_of_a_full_value_table() -> None:
    # 1-bit flags name both values: nothing to check; the decoder accepts 0 and 1
    p = Protocol()
    dec = FrameDecoder(p, DAEMON_RX)
    enc = cantools.database.load_string(DBC_TEXT).get_message_by_name("ENCODER")
    for bit in (0, 1):
        values = {s.name: (bit if s.length == 1 else 0) for s in enc.signals}
        out = dec.decode(_frame(p, "ENCODER", data=enc.encode(values)))
        assert out == ("ENCODER", values)
