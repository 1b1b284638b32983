"""Survivors of `make mutation` in drivers/codec.py and drivers/dbc_layout.py.

The codec's generated encoder hands any frame its fast path fails on to the reference
encoder, so a mutant that breaks the fast path (a wrong bit helper, a wrong segment) gives
the right bytes, only slower: the module docstring's promise is that a valid frame costs one
``struct`` call. The tests here therefore check (a) every byte and value against cantools on
random layouts the shipped and synthetic DBCs lack (floats of 32 and 64 bits off byte
boundaries, fields crossing 1 to 7 bytes, byte tables at every shift, padding, narrow
ranges, partial value tables), and (b) that a valid frame never reaches the reference
encoder. Layouts, values and bytes come from a seeded ``random.Random``; expected bytes and
values from cantools; the expected struct formats from the segmenting rule read off the DBC
by hand.
"""

from __future__ import annotations

import json
import math
import random
import struct

import cantools
import pytest

from drivers import dbc_layout
from drivers.codec import FrameCodec
from drivers.dbc_layout import (
    DEFAULT_DBC,
    DEFAULT_LAYOUT,
    DbcLayout,
    MessageLayout,
    layout_from_dbc,
    load_layout,
)
from drivers.protocol import Protocol
from tests.test_codec import SYNTH_DBC, _draw, _same

HEAD = 'VERSION ""\nNS_ :\nBS_:\nBU_: A B\n'


def _signal(rng: random.Random, name: str, pos: int, room: int) -> tuple[str, int, str]:
    """(SG_ line, bits taken, VAL_/SIG_VALTYPE_ tail) for one random signal at bit ``pos``."""
    kinds = ["field", "field", "signed", "scaled"]
    if pos % 8 == 0:
        kinds.append("aligned")
    if room >= 32:
        kinds += ["f32", "f32"]
    if room >= 64:
        kinds += ["f64", "f64"]
    kind = rng.choice(kinds)
    if kind in ("f32", "f64"):
        n = 32 if kind == "f32" else 64
        rng_txt = rng.choice(["0|0", "-1000|1000", "-1E+30|1E+30"])
        tail = f"SIG_VALTYPE_ {{id}} {name} : {1 if n == 32 else 2};\n"
        return f' SG_ {name} : {pos}|{n}@1- (1,0) [{rng_txt}] "" B\n', n, tail
    if kind == "aligned":
        n = rng.choice([w for w in (8, 16, 32, 64) if w <= room])
    else:
        n = rng.randint(1, min(room, 40))
    signed = kind == "signed" and n >= 2 or (kind == "aligned" and rng.random() < 0.5)
    lo = -(1 << (n - 1)) if signed else 0
    hi = (1 << (n - 1)) - 1 if signed else (1 << n) - 1
    scale, offset = ("0.5", "-3") if kind == "scaled" else ("1", "0")
    if rng.random() < 0.4 and hi - lo > 4:  # a range narrower than the width
        lo, hi = lo + rng.randint(0, 2), hi - rng.randint(1, 3)
    f = float(scale)
    pmin, pmax = lo * f + float(offset), hi * f + float(offset)
    fmt = (lambda x: f"{x:g}") if kind == "scaled" else (lambda x: str(int(x)))
    bounds = f"{fmt(pmin)}|{fmt(pmax)}" if rng.random() < 0.8 else "0|0"  # 0|0: no range
    line = f' SG_ {name} : {pos}|{n}@1{"-" if signed else "+"} ({scale},{offset}) [{bounds}] "" B\n'
    tail = ""
    if not signed and kind != "scaled" and n <= 4 and rng.random() < 0.5:
        named = sorted(rng.sample(range(lo, hi + 1), rng.randint(1, hi - lo + 1)))
        tail = f"VAL_ {{id}} {name} " + " ".join(f'{v} "v{v}"' for v in named) + " ;\n"
    return line, n, tail


def _random_dbc(rng: random.Random, count: int) -> str:
    body, tails = [], []
    for k in range(count):
        # 12 and 16 bytes (CAN FD lengths: the codec takes any) to fit a 64-bit float off
        # byte boundaries
        length = rng.choice([1, 2, 3, 4, 5, 6, 7, 8, 8, 12, 16])
        lines, pos, i = [], 0, 0
        while pos < 8 * length:
            pos += rng.choice([0, 0, 0, 1, 3, 8])
            room = 8 * length - pos
            if room <= 0:
                break
            line, n, tail = _signal(rng, f"s{i}", pos, room)
            lines.append(line)
            tails.append(tail.replace("{id}", str(200 + k)))
            pos += n
            i += 1
        body.append(f"BO_ {200 + k} M{k}: {length} A\n" + "".join(lines))
    return HEAD + "".join(body) + FIXED + "".join(tails)


# Layouts a random draw may miss: one field filling a 3-byte container, signed and scaled
# fields sharing a byte, a float and an unranged integer field in one container, byte-table
# fields with ranges not starting at 0, a 2-byte container of plain fields, a table byte
# before a ranged item, and 8-bit items whose DBC range is narrower than the width at one
# end only (a check the width bounds must not skip).
FIXED = """BO_ 290 FULL24: 3 A
 SG_ s : 0|24@1+ (1,0) [0|0] "" B
BO_ 291 MIXBYTE: 2 A
 SG_ a : 0|3@1- (1,0) [-4|3] "" B
 SG_ b : 3|5@1+ (1,0) [0|31] "" B
 SG_ c : 8|4@1+ (0.5,1) [1|8.5] "" B
 SG_ d : 12|4@1+ (1,0) [0|0] "" B
BO_ 292 FLOATMIX: 8 A
 SG_ a : 0|5@1+ (1,0) [0|0] "" B
 SG_ f : 5|32@1- (1,0) [0|0] "" B
 SG_ b : 37|27@1- (1,0) [0|0] "" B
BO_ 293 NARROWBYTE: 1 A
 SG_ a : 0|4@1+ (1,0) [2|9] "" B
 SG_ b : 4|4@1+ (1,0) [1|14] "" B
BO_ 294 TWOBYTE: 2 A
 SG_ a : 0|6@1+ (1,0) [1|60] "" B
 SG_ b : 6|10@1+ (1,0) [3|1000] "" B
BO_ 295 TABLETHEN: 2 A
 SG_ a : 0|4@1+ (1,0) [0|15] "" B
 SG_ b : 4|4@1+ (1,0) [0|15] "" B
 SG_ c : 8|8@1+ (1,0) [5|200] "" B
BO_ 296 EDGES: 8 A
 SG_ s1 : 0|8@1- (1,0) [0|127] "" B
 SG_ s2 : 8|8@1- (1,0) [-64|127] "" B
 SG_ s3 : 16|8@1- (1,0) [-128|63] "" B
 SG_ s4 : 24|8@1- (1,0) [-128|126] "" B
 SG_ u1 : 32|8@1+ (1,0) [1|255] "" B
 SG_ u2 : 40|8@1+ (1,0) [0|127] "" B
 SG_ u3 : 48|8@1+ (1,0) [0|254] "" B
 SG_ s5 : 56|8@1- (1,0) [-128|-1] "" B
SIG_VALTYPE_ 292 f : 1;
"""


RANDOM_DBC = _random_dbc(random.Random("codec layouts"), 80)


def _one_short_item(message) -> bool:
    """One aligned signal shorter than its message: one_integer mode cannot build it (below)."""
    if len(message.signals) != 1:
        return False
    s = message.signals[0]
    return s.start == 0 and s.length in (8, 16, 32, 64) and s.length < 8 * message.length


def _messages(one_integer: bool = False):
    db = cantools.database.load_string(RANDOM_DBC, database_format="dbc", strict=True)
    return [m for m in db.messages if not (one_integer and _one_short_item(m))]


@pytest.fixture
def slow_calls(monkeypatch) -> list:
    """Every call of the reference encoder from codecs built in this test."""
    calls: list = []
    original = FrameCodec.encode_checked

    def counting(self, values):
        calls.append(self.name)
        return original(self, values)

    monkeypatch.setattr(FrameCodec, "encode_checked", counting)
    return calls


@pytest.mark.parametrize("one_integer", [False, True], ids=["struct", "one_integer"])
def test_random_layouts_encode_like_cantools_without_the_reference_path(
    one_integer, slow_calls
) -> None:
    rng = random.Random(f"values {one_integer}")
    kinds = set()
    for message in _messages(one_integer):
        codec = FrameCodec(MessageLayout.from_cantools(message), one_integer=one_integer)
        scaled = any(s.scale != 1 or s.offset != 0 for s in message.signals)
        for s in message.signals:
            kinds.add((s.is_float, s.length, s.start % 8 == 0))
        for i in range(60):
            values = {s.name: _draw(rng, s) for s in message.signals}
            if i % 3 == 0:  # NaN and infinities are valid values of a float without a range
                unranged = [s.name for s in message.signals if s.is_float and s.minimum is None]
                values |= {n: rng.choice([math.nan, math.inf, -math.inf]) for n in unranged}
            before = len(slow_calls)
            expected = message.encode(values, strict=True)
            assert codec.encode(values) == expected, values
            if not scaled:  # a valid frame of raw values: one struct call, no fallback
                assert len(slow_calls) == before, (message.name, codec.source)
    # the layouts include floats of both widths off byte boundaries
    assert (True, 32, False) in kinds and (True, 64, False) in kinds


@pytest.mark.parametrize("one_integer", [False, True], ids=["struct", "one_integer"])
def test_random_layouts_decode_like_cantools(one_integer) -> None:
    rng = random.Random(f"bytes {one_integer}")
    for message in _messages(one_integer):
        codec = FrameCodec(MessageLayout.from_cantools(message), one_integer=one_integer)
        for raw in [b"\xff" * message.length] + [rng.randbytes(message.length) for _ in range(80)]:
            expected = message.decode(raw, decode_choices=False, scaling=True)
            assert _same(codec.decode(raw), expected), (message.name, raw.hex(), codec.source)
            bad = any(
                s.is_float and not math.isfinite(expected[s.name]) for s in message.signals
            ) or any(
                s.choices and len(s.choices) < (1 << s.length) and expected[s.name] not in s.choices
                for s in message.signals
            )
            valid = codec.decode_valid(raw)
            assert (valid is None) == bad, (message.name, raw.hex())
            if valid is not None:
                assert _same(valid, expected)


def test_values_outside_a_narrow_range_are_refused_on_every_path() -> None:
    rng = random.Random("outside")
    refused = 0
    for message in _messages():
        if any(s.scale != 1 or s.offset != 0 for s in message.signals):
            continue
        codec = FrameCodec(MessageLayout.from_cantools(message))
        base = {s.name: _draw(rng, s) for s in message.signals}
        for s in message.signals:
            if s.minimum is None:
                continue  # no DBC range: every value of the width is in range
            if s.is_float:
                outside = [s.minimum * 1.5, s.maximum * 1.5, math.nan]
            else:
                outside = [s.minimum - 1, s.maximum + 1]
            for v in outside:
                with pytest.raises(ValueError, match=rf"^{message.name}\.{s.name} = "):
                    codec.encode({**base, s.name: v})
                refused += 1
    assert refused > 100


# The segmenting rule, applied by hand to tests/test_codec.py's synthetic DBC: an aligned
# signal is its own item; other bytes join while a bit field crosses the boundary between
# them; a byte no signal starts in is padding (x); containers of 1, 2, 4, 8 bytes are
# integers (B, H, I, Q), others bytes (3s).
SYNTH_FORMATS = {
    # temp 0-11, speed 12-21, offs 22-31 join bytes 0-3; small 32-36 and f32 37-63: 4-7
    "SCALED": "<II",
    "DOUBLE": "<d",
    "FLOAT": "<f",
    # lo, wide 2-21, nib 22-23: bytes 0-2; 3 and 4 padding; word aligned at 5; top in 7
    "CROSSING": "<3sxxhB",
    "WIDE": "<Q",
    "WIDESIGNED": "<q",
    # flag 0-3, g 4-35, rest 36-47: bytes 0-5 joined
    "OFFFLOAT": "<6s",
    # byte 0 padding, a aligned at 1, bytes 2 and 3 padding, b in 4, 5 padding
    "PADDED": "<xBxxBx",
    # a 0-2, b 3-7 in byte 0; c aligned at 1
    "NIBBLES": "<Bb",
}


def test_synthetic_messages_segment_by_the_rule() -> None:
    db = cantools.database.load_string(SYNTH_DBC, database_format="dbc", strict=True)
    for message in db.messages:
        codec = FrameCodec(MessageLayout.from_cantools(message))
        fmt = codec.struct.format.replace("1x", "x")
        assert fmt == SYNTH_FORMATS[message.name], message.name
        if len(message.signals) > 1:  # one_integer: the whole frame is one container
            one = FrameCodec(MessageLayout.from_cantools(message), one_integer=True)
            n = message.length
            assert one.struct.format == "<" + {1: "B", 2: "H", 4: "I", 8: "Q"}.get(n, f"{n}s")


def test_one_integer_mode_builds_a_frame_longer_than_its_lone_aligned_signal() -> None:
    # a 2-byte message whose only signal is byte 0: one_integer mode made the struct the
    # signal's item ("<b", 1 byte) and refused its own layout; the default mode pads ("<b1x")
    dbc = HEAD + 'BO_ 300 SHORT: 2 A\n SG_ s : 0|8@1- (1,0) [-128|127] "" B\n'
    message = cantools.database.load_string(dbc, database_format="dbc").messages[0]
    assert FrameCodec(MessageLayout.from_cantools(message)).struct.format == "<b1x"
    codec = FrameCodec(MessageLayout.from_cantools(message), one_integer=True)
    assert codec.decode(b"\xff\x00") == message.decode(b"\xff\x00")


def test_layout_lookups_name_what_is_missing() -> None:
    layout = layout_from_dbc(DEFAULT_DBC.read_text(encoding="cp1252"))
    with pytest.raises(KeyError, match="the DBC has no message 'NOPE'"):
        layout.message("NOPE")
    with pytest.raises(KeyError, match="COMMAND has no signal 'nope'"):
        layout.message("COMMAND").signal("nope")
    # the lookups find the first of the DBC's order, not the first entry only
    last = layout.messages[-1]
    assert layout.message(last.name) is last
    assert last.signal(last.signals[-1].name) is last.signals[-1]
    assert DbcLayout.from_json(layout.to_json()) == layout


def test_float_bit_helpers_against_struct() -> None:
    # the codec's f32/f64 helpers are the struct round trip; checked on random bit patterns
    from drivers import codec as c

    rng = random.Random("bits")
    for _ in range(200):
        b32, b64 = rng.getrandbits(32), rng.getrandbits(64)
        x32 = struct.unpack("<f", b32.to_bytes(4, "little"))[0]
        x64 = struct.unpack("<d", b64.to_bytes(8, "little"))[0]
        assert _same({"x": c._f32_from_bits(b32)}, {"x": x32})
        assert _same({"x": c._f64_from_bits(b64)}, {"x": x64})
        if math.isfinite(x32) and not math.isnan(x32):
            assert c._f32_bits(x32) == b32
        if not math.isnan(x64):
            assert c._f64_bits(x64) == b64


# ---- dbc_layout: the shipped file, the cache's format, regenerating ---------------------------

ATTRS = """BA_DEF_ "HilIdBase" INT 0 1696;
BA_DEF_ "HilNodeId" INT 1 15;
BA_DEF_ BO_ "HilNodeAddressed" INT 0 1;
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "HilIdBase" 0;
BA_DEF_DEF_ "HilNodeId" 1;
BA_DEF_DEF_ "HilNodeAddressed" 0;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "HilIdBase" 256;
BA_ "HilNodeId" 1;
"""


def test_the_shipped_layout_file_is_what_regenerating_writes(tmp_path) -> None:
    # the JSON in the package was written by write_layout: the same text, byte for byte
    shipped = DEFAULT_LAYOUT.read_text(encoding="utf-8")
    out = tmp_path / "sub.json"
    assert dbc_layout.write_layout(DEFAULT_DBC, out) == out  # the path given, nothing else
    assert out.read_text(encoding="utf-8") == shipped
    assert shipped.startswith('{\n "format": 1,\n "dbc_sha256": ')  # one-space indent


def test_regenerating_without_a_path_writes_next_to_the_dbc(tmp_path, monkeypatch, capsys):
    target = tmp_path / "rig.layout.json"
    monkeypatch.setattr(dbc_layout, "DEFAULT_LAYOUT", target)
    dbc_layout._main([])
    assert capsys.readouterr().out == f"wrote {target}\n"
    assert target.read_text(encoding="utf-8") == DEFAULT_LAYOUT_TEXT


DEFAULT_LAYOUT_TEXT = DEFAULT_LAYOUT.read_text(encoding="utf-8")


def test_the_regenerating_command_says_what_it_does(capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        dbc_layout._main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m drivers.dbc_layout")
    assert "Regenerate drivers/rig.layout.json from drivers/rig.dbc (after editing it)." in out
    with pytest.raises(SystemExit):
        dbc_layout._main(["--no-such-option"])


def test_a_layout_without_its_format_number_is_refused() -> None:
    good = json.loads(DEFAULT_LAYOUT_TEXT)
    for raw in ({k: v for k, v in good.items() if k != "format"}, {**good, "format": 2}):
        with pytest.raises(ValueError, match="^layout format is not 1$"):
            DbcLayout.from_json(json.dumps(raw))


def test_a_dbc_without_version_and_with_cp1252_text_is_read_from_a_file(tmp_path) -> None:
    # cp1252 (not UTF-8) bytes in a unit: read as cp1252 by the file path and by the parse
    text = HEAD + 'BO_ 256 TEMP: 2 A\n SG_ t : 0|16@1- (0.1,0) [-50|150] "\xb0C" B\n' + ATTRS
    path = tmp_path / "own.dbc"
    path.write_bytes(text.encode("cp1252"))
    expected = cantools.database.load_file(str(path), encoding="cp1252", strict=True)
    for source in (path, str(path)):
        got_text, layout = load_layout(source, None)
        assert got_text == text
        assert layout.version == ""  # VERSION "" stays empty
        (m,) = layout.messages
        (e,) = expected.messages
        assert (m.name, m.frame_id, m.length) == (e.name, e.frame_id, e.length)
        assert m.signal("t").scale == 0.1 and m.signal("t").minimum == -50


def test_protocol_keeps_its_dbc_path_and_names_a_missing_cycle_time(tmp_path) -> None:
    p = Protocol()
    assert p.dbc_path == DEFAULT_DBC
    own = tmp_path / "rig.dbc"
    own.write_bytes(DEFAULT_DBC.read_bytes())
    assert Protocol(dbc_path=own).dbc_path == own
    no_cycle = next(n for n, m in p.layouts.items() if m.cycle_time_ms is None)
    with pytest.raises(KeyError, match=f"{no_cycle} has no GenMsgCycleTime in the DBC"):
        p.cycle_time_s(no_cycle)


def test_protocol_messages_are_plain_data_frames() -> None:
    p = Protocol()
    msg = p.message("SYNC", {"seq": 7}, timestamp=1.5)
    assert msg.is_extended_id is False
    assert msg.is_remote_frame is False
    assert msg.is_error_frame is False
    assert msg.is_fd is False
    assert msg.channel is None
    assert msg.dlc == p.codecs["SYNC"].length == len(msg.data)
    assert msg.timestamp == 1.5 and msg.arbitration_id == p.ids["SYNC"]


def test_a_byte_of_plain_unsigned_fields_decodes_and_encodes_by_one_table_lookup() -> None:
    # the module's documented fast path (ENCODER's status bits): two fields are enough
    db = cantools.database.load_string(SYNTH_DBC, database_format="dbc", strict=True)
    codec = FrameCodec(MessageLayout.from_cantools(db.get_message_by_name("NIBBLES")))
    assert "t0_0, t0_1 = _t0[c0]" in codec.source  # decode: byte 0 (fields a, b) by table
    assert "_e0[s0, s1]" in codec.source  # encode: the inverse table, which is the range check
    message = db.get_message_by_name("NIBBLES")
    assert codec.encode({"a": 7, "b": 20, "c": -1}) == message.encode(
        {"a": 7, "b": 20, "c": -1}, strict=True
    )
    with pytest.raises(ValueError, match=r"^NIBBLES\.b = 21: "):
        codec.encode({"a": 7, "b": 21, "c": -1})


@pytest.mark.parametrize(("name", "value"), [("s", 1 << 24), ("s", -1), ("t", 2048), ("t", -2049)])
def test_an_integer_without_a_dbc_range_refuses_values_beyond_its_width(name, value) -> None:
    # cantools refuses (OverflowError); the codec's reference path masked the value to the
    # width (1 << 24 was sent as 0): a wrong value went out as a different valid one
    dbc = (
        HEAD
        + 'BO_ 300 U: 3 A\n SG_ s : 0|24@1+ (1,0) [0|0] "" B\n'
        + 'BO_ 301 S: 2 A\n SG_ a : 0|4@1+ (1,0) [0|15] "" B\n SG_ t : 4|12@1- (1,0) [0|0] "" B\n'
    )
    db = cantools.database.load_string(dbc, database_format="dbc", strict=True)
    message = next(m for m in db.messages if name in [s.name for s in m.signals])
    values = {s.name: 1 for s in message.signals} | {name: value}
    with pytest.raises(OverflowError):
        message.encode(values, strict=True)
    with pytest.raises(ValueError, match=rf"^{message.name}\.{name} = "):
        FrameCodec(MessageLayout.from_cantools(message)).encode(values)
