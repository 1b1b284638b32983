"""Fuzzing the receive paths: random CAN frames into ``FrameDecoder.decode`` and the emulator.

Frames are drawn near the protocol's ids (each id and its neighbours), anywhere in the 11- and
29-bit spaces, with DLC 0-8 (data length agreeing or not), remote, error and FD flags, and
COMMAND/SYNC payloads built field by field with ``struct`` (NaN, inf, huge float32 values,
every mode byte), independently of the codec under test. The oracles are cantools (the
DBC's own decoder) and the DBC's signal ranges and value tables; the counters are checked
against a classification made here from the frame's bytes.
"""

from __future__ import annotations

import math
import struct
from collections import Counter

import can
import cantools
from hypothesis import given
from hypothesis import strategies as st

from drivers.protocol import (
    COMMAND,
    DAEMON_HEARTBEAT,
    DAEMON_RX,
    DEFAULT_DBC,
    RIG_RX,
    SEQ_MODULUS,
    SYNC,
    FrameDecoder,
    Protocol,
)
from hil.config import load_config
from plant_emulator.emulator import Emulator, EmulatorSettings
from plant_emulator.models import make_plant
from tests.fuzz_settings import fuzz

PROTO = Protocol()
#: the DBC as cantools reads it (node 1, id base 0x100: the file's own addressing)
DBC = cantools.database.load_string(DEFAULT_DBC.read_text(encoding="cp1252"), strict=True)
OUR_IDS = sorted(PROTO.ids.values())
NEAR_IDS = sorted({i + d for i in OUR_IDS for d in (-1, 0, 1)})
FLOAT32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
#: kinds the emulator adds through FrameDecoder.count (not the decoder's own verdicts)
EMULATOR_KINDS = ("repeated_seq", "unexpected_seq", "wrong_mode")


def _std_id() -> st.SearchStrategy[int]:
    return st.one_of(st.sampled_from(NEAR_IDS), st.integers(0, 0x7FF))


def _command_payload() -> st.SearchStrategy[bytes]:
    """COMMAND bytes by field: float32 value (NaN and inf among them, or any 32 bits), seq,
    mode byte, flag bits."""
    value = st.one_of(
        st.floats(width=32, allow_nan=True, allow_infinity=True).map(
            lambda v: struct.pack("<f", v)
        ),
        st.sampled_from([math.nan, math.inf, -math.inf, FLOAT32_MAX, -FLOAT32_MAX, 3.84]).map(
            lambda v: struct.pack("<f", v)
        ),
        st.binary(min_size=4, max_size=4),  # any bits: NaNs with payloads, denormals
    )
    return st.builds(
        lambda v, seq, mode, bits: v + struct.pack("<HBB", seq, mode, bits),
        value,
        st.integers(0, 0xFFFF),
        st.one_of(st.integers(0, 3), st.integers(0, 255)),
        st.integers(0, 255),
    )


#: a payload of the right length for each message, drawn field by field where it matters
PAYLOADS = {
    "COMMAND": _command_payload(),
    "SYNC": st.integers(0, 0xFFFF).map(lambda s: struct.pack("<H", s)),
    "DAEMON_HEARTBEAT": st.builds(bytes, st.lists(st.integers(0, 7), min_size=2, max_size=2)),
    "HEARTBEAT": st.builds(bytes, st.lists(st.integers(0, 7), min_size=2, max_size=2)),
    "EMCY": st.one_of(
        st.sampled_from(sorted(PROTO.choices("EMCY", "code").values())),
        st.integers(0, 0xFFFF),
    ).map(lambda c: struct.pack("<H", c)),
    "ENCODER": st.binary(min_size=8, max_size=8),
}
assert set(PAYLOADS) == set(PROTO.ids)


@st.composite
def frames(draw) -> can.Message:
    """A CAN frame as a bus might deliver it, well-formed or not (python-can's check off):
    half aimed at one of our messages (its id, a payload of its length), half anywhere."""
    rare = st.integers(0, 14).map(lambda v: v == 0)
    remote, error, fd = draw(rare), draw(rare), draw(rare)
    extended = draw(st.integers(0, 9)) == 0
    if draw(st.booleans()):
        name = draw(st.sampled_from(sorted(PAYLOADS)))
        arb, data = PROTO.ids[name], draw(PAYLOADS[name])
    else:
        arb = draw(st.integers(0, 0x1FFFFFFF)) if extended else draw(_std_id())
        data = draw(st.binary(min_size=0, max_size=64 if fd else 8))
    dlc = len(data) if draw(st.integers(0, 4)) else draw(st.integers(0, 8))
    return can.Message(
        arbitration_id=arb,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=fd,
        dlc=dlc,
        data=data,
        check=False,
    )


def _dbc_verdict(msg: can.Message, accept: tuple[str, ...]) -> str:
    """What the decoder must do with ``msg``, from the DBC through cantools: "foreign",
    a malformed kind, or "accepted"."""
    ours = {PROTO.ids[n]: n for n in accept}
    if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id not in ours:
        return "foreign"
    if msg.is_remote_frame:
        return "remote_frame"
    if msg.is_fd:
        return "fd_frame"
    dbc_msg = DBC.get_message_by_frame_id(msg.arbitration_id)
    if len(msg.data) != dbc_msg.length or msg.dlc != dbc_msg.length:
        return "wrong_dlc"
    values = DBC.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    for s in dbc_msg.signals:
        if s.is_float and not math.isfinite(values[s.name]):
            return "non_finite"
    for s in dbc_msg.signals:
        if s.choices and len(s.choices) < (1 << s.length) and values[s.name] not in s.choices:
            return f"unknown_{s.name}"
    return "accepted"


def _assert_in_dbc_ranges(name: str, values: dict) -> None:
    dbc_msg = DBC.get_message_by_name(name)
    assert set(values) == {s.name for s in dbc_msg.signals}
    for s in dbc_msg.signals:
        v = values[s.name]
        assert math.isfinite(v), (name, s.name, v)
        assert s.minimum is None or v >= s.minimum, (name, s.name, v, s.minimum)
        assert s.maximum is None or v <= s.maximum, (name, s.name, v, s.maximum)


# --- the decoder ---------------------------------------------------------------------------


@fuzz(500)
@given(st.lists(frames(), min_size=1, max_size=20), st.sampled_from([RIG_RX, DAEMON_RX]))
def test_decoder_never_raises_and_decodes_within_the_dbc_or_counts(
    msgs: list[can.Message], accept: tuple[str, ...]
) -> None:
    dec = FrameDecoder(PROTO, accept)
    expected: Counter[str] = Counter()
    for msg in msgs:
        verdict = _dbc_verdict(msg, accept)
        expected[verdict] += 1
        out = dec.decode(msg)  # must not raise
        if verdict != "accepted":
            assert out is None, (msg, verdict, out)
            continue
        assert out is not None, (msg, dict(dec.malformed))
        name, values = out
        assert PROTO.ids[name] == msg.arbitration_id
        _assert_in_dbc_ranges(name, values)
        assert values == DBC.decode_message(
            msg.arbitration_id, bytes(msg.data), decode_choices=False
        )
    assert dec.accepted == expected.pop("accepted", 0)
    assert dec.foreign == expected.pop("foreign", 0)
    assert dict(dec.malformed) == dict(expected)
    assert dec.accepted + dec.foreign + dec.malformed_total == len(msgs)


# --- the emulator's handle -----------------------------------------------------------------

CFG = load_config("configs/ma_hori_stable.yaml")
SETTINGS = EmulatorSettings.from_config(CFG)
ENCODER_ID = PROTO.ids["ENCODER"]
#: one plant for every example (the Emulator resets it; building one costs ~80 ms)
PLANT = make_plant(CFG.rig, CFG.encoder)


def _sync_frame(seq: int) -> can.Message:
    return PROTO.message(SYNC, {"seq": seq % SEQ_MODULUS})


#: one step of a session: a valid SYNC after a seq step, a COMMAND for the last seq, any
#: frame, or time passing (long enough, at times, to trip the watchdogs)
STEPS = st.one_of(
    st.tuples(
        st.just("sync"), st.sampled_from([1, 1, 1, 0, 2, 7, 150, 40_000]) | st.integers(0, 65535)
    ),
    st.tuples(
        st.just("command"),
        st.tuples(
            st.floats(width=32, allow_nan=False, allow_infinity=False)
            | st.sampled_from([3.84, -3.84, 1e30, FLOAT32_MAX, -FLOAT32_MAX]),
            st.integers(0, 2),
            st.integers(0, 1),
            st.integers(0, 1),
        ),
    ),
    st.tuples(st.just("frame"), frames()),
    st.tuples(st.just("wait"), st.sampled_from([0.0, 0.0005, 0.001, 0.03, 0.2])),
)


def _plant_finite(plant) -> None:
    for key, v in plant.state().items():
        assert isinstance(v, bool | int) or math.isfinite(v), (key, v)
    assert abs(plant.applied_input) <= CFG.rig.drive.limit * (1 + 1e-9)


class _Expected:
    """Counts kept here from the frames fed, by the DBC verdict and the documented seq rule."""

    def __init__(self) -> None:
        self.verdicts: Counter[str] = Counter()
        self.syncs = self.commands = self.heartbeats = self.sync_backwards = 0
        self.last_seq: int | None = None

    def feed(self, msg: can.Message) -> None:
        verdict = _dbc_verdict(msg, RIG_RX)
        self.verdicts[verdict] += 1
        if verdict != "accepted":
            return
        name = DBC.get_message_by_frame_id(msg.arbitration_id).name
        if name == SYNC:
            self.syncs += 1
            seq = struct.unpack("<H", bytes(msg.data))[0]
            if self.last_seq is not None and (seq - self.last_seq) % SEQ_MODULUS >= 1 << 15:
                self.sync_backwards += 1  # backwards: counted unexpected_seq, one step on
            self.last_seq = seq
        elif name == COMMAND:
            self.commands += 1
        elif name == DAEMON_HEARTBEAT:
            self.heartbeats += 1


def _feed(em: Emulator, exp: _Expected, msg: can.Message, now: float) -> int:
    """Hand ``msg`` to the emulator; check the plant's time step; return ENCODERs sent."""
    t_before = em.plant.time_s
    exp.feed(msg)
    out = em.handle(msg, now)
    step = em.plant.time_s - t_before
    bound = max(SETTINGS.max_sync_catch_up_s, SETTINGS.period_s)
    assert -1e-12 <= step <= bound + 1e-9, (step, bound)
    _plant_finite(em.plant)
    return sum(1 for m in out if m.arbitration_id == ENCODER_ID)


@fuzz(400)
@given(st.lists(STEPS, min_size=10, max_size=80))
def test_emulator_handle_never_raises_keeps_the_plant_finite_and_counts_add_up(steps) -> None:
    em = Emulator(SETTINGS, PLANT, clock=lambda: 0.0, protocol=PROTO)
    assert em.plant.time_s == 0.0
    exp = _Expected()
    now, seq, encoders = 0.0, 0, 0
    em.start(now)
    for kind, arg in steps:
        if kind == "wait":
            now += arg
            em.poll(now)
            continue
        if kind == "sync":
            seq = (seq + arg) % SEQ_MODULUS
            msg = _sync_frame(seq)
        elif kind == "command":
            value, mode, enable, reset = arg
            fields = {"value": value, "seq": seq, "mode": mode, "enable": enable}
            msg = PROTO.message(COMMAND, {**fields, "fault_reset": reset, "saturated": 0})
        else:
            msg = arg
        encoders += _feed(em, exp, msg, now)
        now += 0.0002
    dec = em.decoder
    own = {k: dec.malformed[k] for k in EMULATOR_KINDS}
    decoder_kinds = {k: n for k, n in dec.malformed.items() if k not in EMULATOR_KINDS}
    fed = sum(exp.verdicts.values())
    assert dec.accepted + dec.foreign + sum(decoder_kinds.values()) == fed
    assert dec.accepted == exp.verdicts["accepted"]
    assert dec.foreign == exp.verdicts["foreign"]
    assert em.stats["syncs"] == exp.syncs == encoders
    assert em.stats["daemon_heartbeats"] == exp.heartbeats
    command_verdicts = own["unexpected_seq"] - exp.sync_backwards + own["wrong_mode"]
    assert em.stats["commands"] + command_verdicts == exp.commands
    if em.fault:  # a latched fault holds the input at zero over the next period
        seq = (seq + 1) % SEQ_MODULUS
        em.handle(_sync_frame(seq), now)
        assert em.plant.state()["command"] == 0.0
