"""The rig protocol: ``drivers/rig.dbc`` through cantools, re-addressed for a node and id base.

The DBC is the only description of the frame layouts. For the 1 kHz hot path a small codec
is *derived* from the DBC's signal definitions at start-up (shift and mask on one
little-endian integer); the tests check it equal to cantools on every message, so there is
never a second hand-written layout. Received frames go through :class:`FrameDecoder`, which
counts malformed frames by kind and drops them: nothing raises out of the receive path.
The DBC is package data of ``drivers`` (read through :mod:`importlib.resources`), so it
ships inside the wheel.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

import can
import cantools

#: the rig DBC, shipped inside this package (a real file in a checkout and an installed wheel)
DEFAULT_DBC: Traversable = files("drivers").joinpath("rig.dbc")
NODE_ID_MIN, NODE_ID_MAX = 1, 15
#: the highest id base that keeps every id (base + 0x5F) below CANopen's heartbeat range
ID_BASE_MAX = 0x6A0
DEFAULT_ID_BASE = 0x100

#: message names, as the DBC spells them
SYNC, ENCODER, COMMAND = "SYNC", "ENCODER", "COMMAND"
HEARTBEAT, DAEMON_HEARTBEAT, EMCY = "HEARTBEAT", "DAEMON_HEARTBEAT", "EMCY"
#: what the rig receives and what the daemon receives
RIG_RX = (SYNC, COMMAND, DAEMON_HEARTBEAT)
DAEMON_RX = (ENCODER, HEARTBEAT, EMCY)
#: SYNC.seq and COMMAND.seq wrap here (their 16-bit width in the DBC; checked at load)
SEQ_MODULUS = 1 << 16


def validate_address(node_id: int, id_base: int) -> None:
    """Raise ValueError unless node id and id base give valid, non-CANopen 11-bit ids."""
    if isinstance(node_id, bool) or not isinstance(node_id, int):
        raise ValueError(f"node id {node_id!r} must be an integer {NODE_ID_MIN}..{NODE_ID_MAX}")
    if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ValueError(f"node id {node_id} must be in {NODE_ID_MIN}..{NODE_ID_MAX}")
    if isinstance(id_base, bool) or not isinstance(id_base, int):
        raise ValueError(f"id base {id_base!r} must be an integer 0..{ID_BASE_MAX:#x}")
    if not 0 <= id_base <= ID_BASE_MAX:
        raise ValueError(f"id base {id_base:#x} must be in 0x0..{ID_BASE_MAX:#x}")


@dataclass(frozen=True)
class _Field:
    name: str
    start: int
    length: int
    signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


class FrameCodec:
    """Encode/decode one message, derived from its cantools definition (raw values, no choices)."""

    def __init__(self, message: cantools.database.Message):
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        fields = []
        for s in message.signals:
            if s.byte_order != "little_endian" or s.multiplexer_ids or s.is_multiplexer:
                raise ValueError(
                    f"{message.name}.{s.name}: hot-path codec needs plain little-endian"
                )
            if s.is_float and s.length not in (32, 64):
                raise ValueError(f"{message.name}.{s.name}: float signals are 32 or 64 bits")
            fields.append(
                _Field(
                    s.name,
                    s.start,
                    s.length,
                    s.is_signed,
                    s.is_float,
                    float(s.scale),
                    float(s.offset),
                    s.minimum,
                    s.maximum,
                )
            )
        self.fields: tuple[_Field, ...] = tuple(fields)
        self.signal_names = tuple(f.name for f in fields)
        self._plan = tuple(
            (
                f.name,
                f.start,
                f.mask,
                f.is_float,
                (1 << (f.length - 1)) if f.signed else 0,
                1 << f.length,
                f.scale,
                f.offset,
                f.scale != 1.0 or f.offset != 0.0,
                ("<f" if f.length == 32 else "<d") if f.is_float else "",
                f.length // 8,
            )
            for f in fields
        )

    def decode(self, data: bytes | bytearray) -> dict[str, float | int]:
        """Raw signal values from exactly ``length`` bytes (the caller checks the DLC)."""
        raw = int.from_bytes(data, "little")
        out: dict[str, float | int] = {}
        for (
            name,
            start,
            mask,
            is_float,
            sign_bit,
            wrap,
            scale,
            offset,
            scaled,
            fmt,
            nbytes,
        ) in self._plan:
            v = (raw >> start) & mask
            if is_float:
                out[name] = struct.unpack(fmt, v.to_bytes(nbytes, "little"))[0]
                continue
            if v & sign_bit:
                v -= wrap
            out[name] = v * scale + offset if scaled else v
        return out

    def encode(self, values: Mapping[str, float | int]) -> bytes:
        """Bytes for ``values`` (every signal required); integers out of the DBC range raise."""
        raw = 0
        for f, (name, start, mask, is_float, _sb, _w, scale, offset, scaled, fmt, _nb) in zip(
            self.fields, self._plan, strict=True
        ):
            v = values[name]
            if is_float:
                if not (f.minimum is None or f.minimum <= v) or not (
                    f.maximum is None or v <= f.maximum
                ):
                    raise ValueError(f"{self.name}.{name} = {v!r}: outside the DBC range")
                bits = int.from_bytes(struct.pack(fmt, v), "little")
            else:
                if scaled:
                    v = round((v - offset) / scale)
                elif not isinstance(v, int):
                    if v != int(v):
                        raise ValueError(f"{self.name}.{name} = {v!r}: needs an integer")
                    v = int(v)
                lo = f.minimum if f.minimum is not None else -math.inf
                hi = f.maximum if f.maximum is not None else math.inf
                if not lo <= v * scale + offset <= hi:
                    raise ValueError(f"{self.name}.{name} = {v!r}: outside [{lo}, {hi}]")
                bits = v & mask
            raw |= bits << start
        return raw.to_bytes(self.length, "little")


class Protocol:
    """The rig's messages for one node id and id base, loaded from the DBC."""

    def __init__(
        self,
        node_id: int = 1,
        id_base: int = DEFAULT_ID_BASE,
        dbc_path: str | Path | Traversable = DEFAULT_DBC,
    ):
        validate_address(node_id, id_base)
        self.node_id = node_id
        self.id_base = id_base
        source = Path(dbc_path) if isinstance(dbc_path, str) else dbc_path
        self.db = cantools.database.load_string(
            source.read_text(encoding="cp1252"), database_format="dbc", strict=True
        )
        file_attrs = self.db.dbc.attributes
        file_base = file_attrs["HilIdBase"].value
        file_node = file_attrs["HilNodeId"].value
        for m in self.db.messages:
            addressed = self._node_addressed(m)
            offset = m.frame_id - file_base - (file_node if addressed else 0)
            m.frame_id = id_base + offset + (node_id if addressed else 0)
        file_attrs["HilIdBase"].value = id_base
        file_attrs["HilNodeId"].value = node_id
        self.db.refresh()
        self.codecs: dict[str, FrameCodec] = {m.name: FrameCodec(m) for m in self.db.messages}
        self.ids: dict[str, int] = {name: c.frame_id for name, c in self.codecs.items()}
        for name in (SYNC, COMMAND):
            if self.modulus(name, "seq") != SEQ_MODULUS:
                raise ValueError(
                    f"{dbc_path}: {name}.seq is not {SEQ_MODULUS.bit_length() - 1} bits"
                )

    def modulus(self, message: str, signal: str) -> int:
        """Where an unsigned counter signal wraps: 2**(its length in bits)."""
        return 1 << self.db.get_message_by_name(message).get_signal_by_name(signal).length

    def cycle_time_s(self, message: str) -> float:
        """A periodic message's period, the DBC's ``GenMsgCycleTime`` (ms) in s."""
        attr = self.db.get_message_by_name(message).dbc.attributes["GenMsgCycleTime"]
        return attr.value / 1000.0

    @staticmethod
    def _node_addressed(message: cantools.database.Message) -> bool:
        attr = message.dbc.attributes.get("HilNodeAddressed") if message.dbc else None
        return bool(attr.value) if attr is not None else False

    def choices(self, message: str, signal: str) -> dict[str, int]:
        """A signal's value table as name -> raw value (e.g. COMMAND.mode: off/torque_nm/voltage)."""
        sig = self.db.get_message_by_name(message).get_signal_by_name(signal)
        return {str(name): int(value) for value, name in (sig.choices or {}).items()}

    def encode(self, message: str, values: Mapping[str, float | int]) -> bytes:
        return self.codecs[message].encode(values)

    def message(
        self, name: str, values: Mapping[str, float | int], timestamp: float = 0.0
    ) -> can.Message:
        """A ready-to-send python-can message."""
        codec = self.codecs[name]
        return can.Message(
            timestamp=timestamp,
            arbitration_id=codec.frame_id,
            is_extended_id=False,
            dlc=codec.length,
            data=codec.encode(values),
        )

    def filters(self, names: Iterable[str]) -> list[dict]:
        """python-can receive filters (kernel filters on SocketCAN) for these messages."""
        return [{"can_id": self.ids[n], "can_mask": 0x7FF, "extended": False} for n in names]

    def dbc_string(self) -> str:
        """The DBC for this node id and id base (``hil dbc`` writes it)."""
        return self.db.as_dbc_string()


class FrameDecoder:
    """Decodes the messages one side receives; malformed frames are counted by kind, dropped.

    Kinds: ``wrong_dlc``, ``remote_frame``, ``fd_frame``, ``non_finite`` (NaN/inf in a float
    signal), ``unknown_<signal>`` (a value outside the signal's value table, e.g.
    ``unknown_mode``), ``undecodable``; callers add their own (``unexpected_seq``) via
    :meth:`count`. Frames with other ids are not ours and only counted in ``foreign``.
    """

    def __init__(self, protocol: Protocol, accept: Iterable[str]):
        self.protocol = protocol
        self._by_id: dict[
            int, tuple[str, FrameCodec, tuple[tuple[str, frozenset], ...], tuple[str, ...]]
        ] = {}
        for name in accept:
            codec = protocol.codecs[name]
            msg = protocol.db.get_message_by_name(name)
            enums = tuple(
                (s.name, frozenset(int(v) for v in s.choices))
                for s in msg.signals
                if s.choices and len(s.choices) < (1 << s.length)
            )
            floats = tuple(s.name for s in msg.signals if s.is_float)
            self._by_id[codec.frame_id] = (name, codec, enums, floats)
        self.malformed: Counter[str] = Counter()
        self.foreign = 0
        self.accepted = 0

    def count(self, kind: str) -> None:
        """Count one malformed or unexpected frame of ``kind`` (it was dropped)."""
        self.malformed[kind] += 1

    def decode(self, msg: can.Message) -> tuple[str, dict[str, float | int]] | None:
        """``(name, raw values)`` for a well-formed frame of ours, else None (counted)."""
        try:
            if msg.is_error_frame or msg.is_extended_id:
                self.foreign += 1
                return None
            entry = self._by_id.get(msg.arbitration_id)
            if entry is None:
                self.foreign += 1
                return None
            name, codec, enums, floats = entry
            if msg.is_remote_frame:
                self.malformed["remote_frame"] += 1
                return None
            if msg.is_fd:
                self.malformed["fd_frame"] += 1
                return None
            data = msg.data
            if len(data) != codec.length or msg.dlc != codec.length:
                self.malformed["wrong_dlc"] += 1
                return None
            values = codec.decode(data)
            for signal in floats:
                if not math.isfinite(values[signal]):
                    self.malformed["non_finite"] += 1
                    return None
            for signal, allowed in enums:
                if values[signal] not in allowed:
                    self.malformed[f"unknown_{signal}"] += 1
                    return None
            self.accepted += 1
            return name, values
        except Exception:  # the receive path never raises
            self.malformed["undecodable"] += 1
            return None

    @property
    def malformed_total(self) -> int:
        return sum(self.malformed.values())
