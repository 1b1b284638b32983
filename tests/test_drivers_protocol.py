"""drivers/rig.dbc through cantools, the DBC-derived hot-path codec, and malformed frames."""

from __future__ import annotations

import math
import struct
import subprocess
import sys

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.protocol import (
    DAEMON_RX,
    DEFAULT_DBC,
    RIG_RX,
    FrameDecoder,
    Protocol,
    validate_address,
)

PROTO = Protocol()
DB = cantools.database.load_file(str(DEFAULT_DBC))

# The id plan (docs/design.md, "Protocol"), node 1 at base 0x100
DESIGN_IDS = {"SYNC": 0x110, "ENCODER": 0x121, "COMMAND": 0x131, "HEARTBEAT": 0x141, "EMCY": 0x151}


def _signal_values(message: cantools.database.Message):
    parts = {}
    for s in message.signals:
        if s.is_float:
            parts[s.name] = st.floats(width=32, allow_nan=False, allow_infinity=False)
        else:
            lo = int(s.minimum if s.minimum is not None else -(1 << (s.length - 1)))
            hi = int(s.maximum if s.maximum is not None else (1 << s.length) - 1)
            parts[s.name] = st.integers(lo, hi)
    return st.fixed_dictionaries(parts)


def _same(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y:
            return False
    return True


def test_default_ids_are_the_design_table_and_outside_canopen() -> None:
    for name, frame_id in DESIGN_IDS.items():
        assert PROTO.ids[name] == frame_id
    canopen = {0x080, *range(0x081, 0x100), *range(0x181, 0x580), *range(0x581, 0x680)}
    canopen |= set(range(0x701, 0x780))
    assert not set(PROTO.ids.values()) & canopen


def test_every_bit_mode_state_and_code_is_named() -> None:
    enc = DB.get_message_by_name("ENCODER")
    bits = {s.name for s in enc.signals if s.length == 1}
    assert {"enabled", "watchdog_tripped", "fault", "drive_saturated", "booted"} <= bits
    for s in enc.signals + DB.get_message_by_name("COMMAND").signals:
        if s.length == 1:
            assert s.choices and set(s.choices) == {0, 1}, s.name
    assert set(PROTO.choices("COMMAND", "mode")) == {"off", "torque_nm", "voltage"}
    assert PROTO.choices("HEARTBEAT", "state")["boot_up"] == 0
    assert {"no_error", "command_timeout", "sync_timeout"} <= set(PROTO.choices("EMCY", "code"))


@pytest.mark.parametrize("name", [m.name for m in DB.messages])
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_codec_round_trip_equals_cantools(name: str, data) -> None:
    message = DB.get_message_by_name(name)
    values = data.draw(_signal_values(message))
    ours = PROTO.encode(name, values)
    assert ours == message.encode(values, strict=True)
    assert _same(message.decode(ours, decode_choices=False), values)
    assert _same(PROTO.codecs[name].decode(ours), values)


@pytest.mark.parametrize("name", [m.name for m in DB.messages])
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_codec_decodes_any_bytes_like_cantools(name: str, data) -> None:
    message = DB.get_message_by_name(name)
    raw = data.draw(st.binary(min_size=message.length, max_size=message.length))
    expected = message.decode(raw, decode_choices=False, scaling=True, allow_truncated=False)
    assert _same(PROTO.codecs[name].decode(raw), expected)


def test_encode_rejects_out_of_range_integers() -> None:
    with pytest.raises(ValueError):
        PROTO.encode("SYNC", {"seq": 65536})
    with pytest.raises(ValueError):
        PROTO.encode("HEARTBEAT", {"state": -1, "boot_counter": 0})


@settings(max_examples=300, deadline=None)
@given(
    frame_id=st.sampled_from(sorted(PROTO.ids.values()) + [0x7FF, 0x000]),
    payload=st.binary(min_size=0, max_size=8),
    dlc_extra=st.integers(0, 7),
    remote=st.booleans(),
    extended=st.booleans(),
)
def test_random_frames_are_counted_never_raised(
    frame_id, payload, dlc_extra, remote, extended
) -> None:
    for accept in (RIG_RX, DAEMON_RX):
        dec = FrameDecoder(PROTO, accept)
        msg = can.Message(
            arbitration_id=frame_id,
            is_extended_id=extended,
            is_remote_frame=remote,
            data=payload if not remote else None,
            dlc=min(len(payload) + dlc_extra, 15) if not remote else len(payload),
            check=False,
        )
        out = dec.decode(msg)
        assert dec.accepted + dec.malformed_total + dec.foreign == 1
        if out is not None:
            name, values = out
            assert PROTO.ids[name] == frame_id and not extended and not remote
            assert len(payload) == PROTO.codecs[name].length


def _command(value: float, mode: int = 1, seq: int = 1) -> can.Message:
    data = bytearray(
        PROTO.encode(
            "COMMAND",
            {"value": 0.0, "seq": seq, "mode": 1, "enable": 1, "fault_reset": 0, "saturated": 0},
        )
    )
    data[0:4] = struct.pack("<f", value)
    data[6] = mode
    return can.Message(arbitration_id=PROTO.ids["COMMAND"], is_extended_id=False, data=bytes(data))


def test_malformed_kinds_are_counted_separately() -> None:
    dec = FrameDecoder(PROTO, RIG_RX)
    assert dec.decode(_command(1.25)) == (
        "COMMAND",
        {"value": 1.25, "seq": 1, "mode": 1, "enable": 1, "fault_reset": 0, "saturated": 0},
    )
    assert dec.decode(_command(math.nan)) is None
    assert dec.decode(_command(math.inf)) is None
    assert dec.decode(_command(-math.inf)) is None
    assert dec.decode(_command(1.0, mode=7)) is None
    short = can.Message(arbitration_id=PROTO.ids["SYNC"], is_extended_id=False, data=b"\x01")
    assert dec.decode(short) is None
    rtr = can.Message(
        arbitration_id=PROTO.ids["SYNC"], is_extended_id=False, is_remote_frame=True, dlc=2
    )
    assert dec.decode(rtr) is None
    dec.count("unexpected_seq")
    assert dec.malformed == {
        "non_finite": 3,
        "unknown_mode": 1,
        "wrong_dlc": 1,
        "remote_frame": 1,
        "unexpected_seq": 1,
    }
    assert dec.accepted == 1


@pytest.mark.parametrize("node,base", [(0, 0x100), (16, 0x100), (1, 0x6A1), (1, -1), (True, 0x100)])
def test_bad_address_is_refused(node, base) -> None:
    with pytest.raises(ValueError):
        validate_address(node, base)


def test_readdressed_dbc_loads_and_reloads(tmp_path) -> None:
    p = Protocol(node_id=7, id_base=0x300)
    assert p.ids["SYNC"] == 0x310 and p.ids["DAEMON_HEARTBEAT"] == 0x340
    assert p.ids["ENCODER"] == 0x327 and p.ids["COMMAND"] == 0x337
    assert p.ids["HEARTBEAT"] == 0x347 and p.ids["EMCY"] == 0x357
    path = tmp_path / "node7.dbc"
    path.write_text(p.dbc_string())
    db = cantools.database.load_file(str(path))
    assert {m.name: m.frame_id for m in db.messages} == p.ids
    # the written file knows its own node and base: re-addressing it again works
    q = Protocol(node_id=2, id_base=0x100, dbc_path=path)
    assert q.ids == PROTO.ids | {
        "ENCODER": 0x122,
        "COMMAND": 0x132,
        "HEARTBEAT": 0x142,
        "EMCY": 0x152,
    }


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=60
    )


def test_hil_dbc_writes_another_node(tmp_path) -> None:
    out = tmp_path / "n3.dbc"
    r = _hil("dbc", "--node", "3", "--base", "0x200", "-o", str(out))
    assert r.returncode == 0, r.stderr
    db = cantools.database.load_file(str(out))
    assert db.get_message_by_name("ENCODER").frame_id == 0x223
    assert db.get_message_by_name("SYNC").frame_id == 0x210
    r = _hil("dbc", "--node", "16")
    assert r.returncode == 2 and "node id" in r.stderr and "Traceback" not in r.stderr
    r = _hil("dbc")
    assert r.returncode == 0 and "BO_ 289 ENCODER" in r.stdout


def test_every_f32_command_value_is_in_the_dbc_range_and_nan_is_refused() -> None:
    biggest = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]  # the largest finite f32
    for v in (biggest, -biggest):
        values = {"value": v, "seq": 0, "mode": 1, "enable": 1, "fault_reset": 0, "saturated": 0}
        assert PROTO.encode("COMMAND", values) == DB.get_message_by_name("COMMAND").encode(values)
    with pytest.raises(ValueError):
        PROTO.encode("COMMAND", {**values, "value": math.nan})
