"""Log rotation: a run's log as a sequence of complete MCAP files ("parts").

With ``logging.rotate_bytes`` or ``logging.rotate_s`` set, the run's file is named
``<run name>-part000.mcap`` and the writer starts ``-part001``, ``-part002`` ... when either
limit is reached. The next part is created, and its header and metadata are on disk,
*before* the last one is finalised, and the switch happens between two queued frames (a
cycle's records handed off together stay in one file): every record is in exactly one part.
Each part is a complete MCAP on its own: its own schemas and channels (registered on first
use in that file), the run metadata (``hil``, ``run``) and a ``hil.part`` record with its
index, the previous part's file name and the latest ``/hil/config`` record.

Used by :class:`hil.mcapio.pump.Pump` in every writer (process, thread, inline).
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported when a file opens: a run without a log never loads mcap
    from hil.mcapio.filewriter import McapFile

PART_META = "hil.part"
_PART_RE = re.compile(r"-part(\d{3,})\.mcap$")
STREAM_BUFFER_BYTES = 1 << 20
FILE_MODE = 0o640


def part_path(first: Path, index: int) -> Path:
    """The path of part ``index`` of the run whose first part is ``first`` (``...-part000.mcap``)."""
    m = _PART_RE.search(first.name)
    if m is None:
        raise ValueError(f"{first.name!r} is not a first part (…-part000.mcap)")
    return first.with_name(f"{first.name[: m.start()]}-part{index:03d}.mcap")


def is_part(path: Path) -> bool:
    """True for a part file's name (``...-partNNN.mcap``)."""
    return _PART_RE.search(path.name) is not None


def run_first_part(path: Path) -> Path:
    """Part 0 of the run whose part ``path`` is."""
    m = _PART_RE.search(path.name)
    if m is None:
        raise ValueError(f"{path.name!r} is not a part (…-partNNN.mcap)")
    return path.with_name(f"{path.name[: m.start()]}-part000.mcap")


def first_part_name(name: str) -> str:
    """``run.mcap`` -> ``run-part000.mcap`` (the first part's name of a rotated log)."""
    stem = name[: -len(".mcap")] if name.endswith(".mcap") else name
    return f"{stem}-part000.mcap"


def create_part(path: Path) -> IO[bytes]:
    """Create a part exclusively (never overwrite) and open it for buffered writing."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, FILE_MODE)
    return os.fdopen(fd, "wb", buffering=STREAM_BUFFER_BYTES)


@dataclass
class FileSpec:
    """How every file of a run is opened: compression, flush interval and run metadata."""

    compression: str
    flush_interval_s: float
    metadata: dict[str, dict[str, Any]]

    def open(self, stream: IO[bytes], part: dict[str, Any] | None = None) -> McapFile:
        """An MCAP file on ``stream``: header, the run metadata (and ``hil.part``) on disk."""
        from hil.mcapio.filewriter import McapFile

        meta = dict(self.metadata)
        if part is not None:
            meta[PART_META] = part
        return McapFile(
            stream,
            compression=self.compression,
            flush_interval_s=self.flush_interval_s,
            metadata=meta,
        )


@dataclass
class Rotation:
    """When to start the next part, and where: ``first`` is part 0's path.

    A part ends at the first frame boundary after its written bytes (closed chunks) reach
    ``rotate_bytes`` (so a part exceeds it by at most one chunk and its summary) or after
    ``rotate_s`` seconds of writing; None switches a limit off.
    """

    first: Path
    rotate_bytes: int | None = None
    rotate_s: float | None = None
    clock: Callable[[], float] = time.monotonic
    paths: list[Path] = field(default_factory=list)
    _t0: float = 0.0

    def __post_init__(self) -> None:
        self.paths = [self.first]
        self._t0 = self.clock()

    @property
    def index(self) -> int:
        """The current part's index."""
        return len(self.paths) - 1

    def due(self, written_bytes: int) -> bool:
        """True when the current part has reached a limit."""
        if self.rotate_bytes is not None and written_bytes >= self.rotate_bytes:
            return True
        return self.rotate_s is not None and self.clock() - self._t0 >= self.rotate_s

    def next_path(self) -> Path:
        return part_path(self.first, len(self.paths))

    def started(self, path: Path) -> None:
        """The next part is open and being written."""
        self.paths.append(path)
        self._t0 = self.clock()

    def part_record(self, config_json: str = "") -> dict[str, Any]:
        """The ``hil.part`` metadata of the current part."""
        rec: dict[str, Any] = {
            "part": self.index,
            "previous": self.paths[-2].name if len(self.paths) > 1 else "",
            "first": self.first.name,
        }
        if config_json:
            rec["config"] = config_json
        return rec


def rotation_for(path: Path, cfg: Any) -> Rotation | None:
    """The run's :class:`Rotation`, or None when ``cfg`` (a LoggingConfig) sets no limit."""
    rb = getattr(cfg, "rotate_bytes", None)
    rs = getattr(cfg, "rotate_s", None)
    if rb is None and rs is None:
        return None
    return Rotation(path, rotate_bytes=rb, rotate_s=rs)
