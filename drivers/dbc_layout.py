"""What the daemon and the emulator need from a DBC, as plain data, and its cache next to the DBC.

Parsing ``rig.dbc`` with cantools costs about 0.2 s at every start (plus 40 ms to import
cantools). Everything the hot path and the protocol tables need (ids, lengths, signal bit
layouts, ranges, value tables, the node/base attributes and cycle times) is derived from the
parse once and written to ``rig.layout.json``, package data next to the DBC. The JSON carries
the SHA-256 of the DBC text it was derived from: a DBC that does not match (edited, or another
file) is parsed afresh, so the cache can be stale only in speed, never in content.
``tests/test_codec.py`` checks the shipped JSON equal to a fresh parse.

Why package data and not a user cache keyed by the hash: the shipped DBC is the one every run
uses; its layout is then read-only data of the install (no cache directory to create, no
races between processes starting together, the first start is as fast as the next), and a
stale JSON is caught by a test before it ships. A DBC of the user's own (another
``dbc_path`` given to :class:`~drivers.protocol.Protocol`, e.g. ``hil dbc`` output read
back) is rare and parsed each time.

Regenerate after editing the DBC: ``python -m drivers.dbc_layout``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # cantools is imported only where a DBC is parsed
    import cantools

#: the rig DBC, shipped inside this package (a real file in a checkout and an installed wheel)
DEFAULT_DBC: Traversable = files("drivers").joinpath("rig.dbc")
#: its derived layout, package data next to it
DEFAULT_LAYOUT: Traversable = files("drivers").joinpath("rig.layout.json")
#: DBC files are cp1252 (Vector's tools write it; cantools reads it so)
DBC_ENCODING = "cp1252"
LAYOUT_FORMAT = 1


@dataclass(frozen=True)
class SignalLayout:
    """One signal as the codec needs it: bits, kind, conversion, range, value table."""

    name: str
    start: int  #: least significant bit (little-endian numbering)
    length: int  #: bits
    signed: bool
    is_float: bool
    scale: float | int
    offset: float | int
    minimum: float | int | None
    maximum: float | int | None
    #: (raw value, name) pairs of the value table, in the DBC's order
    choices: tuple[tuple[int, str], ...] = ()

    @property
    def scaled(self) -> bool:
        return self.scale != 1 or self.offset != 0


@dataclass(frozen=True)
class MessageLayout:
    """One message: id, length, its signals in the DBC's order, and its two attributes."""

    name: str
    frame_id: int
    length: int  #: bytes
    signals: tuple[SignalLayout, ...]
    node_addressed: bool = False  #: ``HilNodeAddressed``: the id carries the node id
    cycle_time_ms: int | None = None  #: ``GenMsgCycleTime``

    def signal(self, name: str) -> SignalLayout:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"{self.name} has no signal {name!r}")

    @classmethod
    def from_cantools(cls, message: cantools.database.Message) -> MessageLayout:
        """The layout of one cantools message; refuses what the fast codec cannot do."""
        signals = []
        for s in message.signals:
            if s.byte_order != "little_endian" or s.multiplexer_ids or s.is_multiplexer:
                raise ValueError(
                    f"{message.name}.{s.name}: hot-path codec needs plain little-endian"
                )
            if s.is_float and s.length not in (32, 64):
                raise ValueError(f"{message.name}.{s.name}: float signals are 32 or 64 bits")
            choices = tuple((int(v), str(n)) for v, n in (s.choices or {}).items())
            signals.append(
                SignalLayout(
                    s.name,
                    s.start,
                    s.length,
                    s.is_signed,
                    s.is_float,
                    s.scale,
                    s.offset,
                    s.minimum,
                    s.maximum,
                    choices,
                )
            )
        attrs = message.dbc.attributes if message.dbc else {}
        addressed = attrs.get("HilNodeAddressed")
        cycle = attrs.get("GenMsgCycleTime")
        return cls(
            message.name,
            message.frame_id,
            message.length,
            tuple(signals),
            bool(addressed.value) if addressed is not None else False,
            int(cycle.value) if cycle is not None else None,
        )


@dataclass(frozen=True)
class DbcLayout:
    """A whole DBC: its version, the node and id base it is written for, its messages."""

    dbc_sha256: str
    version: str
    id_base: int  #: ``HilIdBase``
    node_id: int  #: ``HilNodeId``
    messages: tuple[MessageLayout, ...]

    def message(self, name: str) -> MessageLayout:
        for m in self.messages:
            if m.name == name:
                return m
        raise KeyError(f"the DBC has no message {name!r}")

    def to_json(self) -> str:
        return json.dumps({"format": LAYOUT_FORMAT, **asdict(self)}, indent=1) + "\n"

    @classmethod
    def from_json(cls, text: str) -> DbcLayout:
        raw = json.loads(text)
        if raw.pop("format", None) != LAYOUT_FORMAT:
            raise ValueError(f"layout format is not {LAYOUT_FORMAT}")
        messages = tuple(
            MessageLayout(
                **{
                    **m,
                    "signals": tuple(
                        SignalLayout(**{**s, "choices": tuple(map(tuple, s["choices"]))})
                        for s in m["signals"]
                    ),
                }
            )
            for m in raw.pop("messages")
        )
        return cls(**raw, messages=messages)


def dbc_sha256(text: str) -> str:
    return hashlib.sha256(text.encode(DBC_ENCODING)).hexdigest()


def parse_dbc(text: str) -> cantools.database.Database:
    """cantools' strict parse (overlapping signals and the like are refused)."""
    import cantools

    return cantools.database.load_string(text, database_format="dbc", strict=True)


def layout_from_dbc(text: str) -> DbcLayout:
    """Derive the layout from the DBC text with cantools (the slow, authoritative way)."""
    db = parse_dbc(text)
    attrs = db.dbc.attributes
    return DbcLayout(
        dbc_sha256(text),
        db.version or "",
        int(attrs["HilIdBase"].value),
        int(attrs["HilNodeId"].value),
        tuple(MessageLayout.from_cantools(m) for m in db.messages),
    )


def _read(source: str | Path | Traversable) -> str:
    path = Path(source) if isinstance(source, str) else source
    return path.read_text(encoding=DBC_ENCODING)


def load_layout(
    dbc: str | Path | Traversable = DEFAULT_DBC, cache: Traversable | Path | None = DEFAULT_LAYOUT
) -> tuple[str, DbcLayout]:
    """``(DBC text, layout)``: from ``cache`` when it was derived from this very text."""
    text = _read(dbc)
    if cache is not None:
        try:
            cached = DbcLayout.from_json(cache.read_text(encoding="utf-8"))
        except (OSError, ValueError, TypeError, KeyError):
            cached = None  # missing or unreadable: the parse below is the truth anyway
        if cached is not None and cached.dbc_sha256 == dbc_sha256(text):
            return text, cached
    return text, layout_from_dbc(text)


def write_layout(dbc: Traversable | Path = DEFAULT_DBC, out: Path | None = None) -> Path:
    """Derive the layout of ``dbc`` afresh and write it (default: next to the shipped DBC)."""
    target = out or Path(str(DEFAULT_LAYOUT))
    target.write_text(layout_from_dbc(_read(dbc)).to_json(), encoding="utf-8")
    return target


def _main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m drivers.dbc_layout",
        description="Regenerate drivers/rig.layout.json from drivers/rig.dbc (after editing it).",
    )
    parser.parse_args(argv)
    print(f"wrote {write_layout()}")


if __name__ == "__main__":
    _main()
