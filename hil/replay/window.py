"""Which part of a log a replay or report reads: ``--start``/``--end`` and ``--topics``.

A bound is seconds from the run's first message (``12.5``) or a cycle index (``seq:1200``).
Seconds are measured on the log's own time base (simulated in a ``hil sim`` log, the wall
clock in a ``hil run`` log), so the same command line selects the same part of either.
Messages without a ``seq`` (frames, events) are selected by time only; a seq bound then
selects by the time of the first and last cycle record inside it (:meth:`Window.resolve`).
A rotated log set (``run-part000.mcap``, ...) is read as one run (:func:`open_run`).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from hil.mcapio.reader import LoggedMessage, LogReader, PartsReader, parts_of
from hil.mcapio.topics import CYCLE, TOPICS

SEQ_PREFIX = "seq:"


class WindowError(ValueError):
    """A bad --start/--end/--topics value: the message names the option, value and form."""


@dataclass(frozen=True)
class Bound:
    """One end of a window: seconds from the first message, or a seq."""

    seconds: float | None = None
    seq: int | None = None

    @classmethod
    def parse(cls, option: str, text: str | None) -> Bound | None:
        if text is None:
            return None
        t = text.strip()
        try:
            if t.startswith(SEQ_PREFIX):
                seq = int(t[len(SEQ_PREFIX) :])
                if seq < 0:
                    raise ValueError
                return cls(seq=seq)
            seconds = float(t)
        except ValueError:
            raise WindowError(
                f"{option} {text!r}: expected seconds from the run's start (e.g. 1.5) "
                f"or a cycle index (e.g. {SEQ_PREFIX}1200)"
            ) from None
        if not (seconds >= 0 and seconds < float("inf")):
            raise WindowError(f"{option} {text!r}: seconds must be finite and >= 0")
        return cls(seconds=seconds)


@dataclass(frozen=True)
class Window:
    """``[start, end]`` (both inclusive, either open) and the topics read (None: all)."""

    start: Bound | None = None
    end: Bound | None = None
    topics: frozenset[str] | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Window:
        topics = getattr(args, "topics", None)
        chosen = None
        if topics:
            chosen = frozenset(t.strip() for t in topics.split(",") if t.strip())
            unknown = sorted(chosen - set(TOPICS))
            if unknown:
                raise WindowError(
                    f"--topics {topics!r}: unknown topic(s) {', '.join(unknown)}; "
                    f"the log's topics are {', '.join(TOPICS)}"
                )
        return cls(
            Bound.parse("--start", getattr(args, "start", None)),
            Bound.parse("--end", getattr(args, "end", None)),
            chosen,
        )

    @property
    def is_all(self) -> bool:
        return self.start is None and self.end is None

    def resolve(self, reader: LogReader) -> tuple[int | None, int | None]:
        """The window as absolute log times ``(lo_ns, hi_ns)`` (None: open) in ``reader``."""
        first = next(iter(reader.messages()), None)
        if first is None:
            return None, None
        t0 = first.log_time_ns
        lo = self._time_of(self.start, reader, t0, first=True)
        hi = self._time_of(self.end, reader, t0, first=False)
        return lo, hi

    def _time_of(self, b: Bound | None, reader: LogReader, t0: int, *, first: bool) -> int | None:
        if b is None:
            return None
        if b.seconds is not None:
            return t0 + round(b.seconds * 1e9)
        hit = None
        for m in reader.messages([CYCLE]):
            seq = m.record().get("seq")
            if isinstance(seq, int) and (seq >= b.seq if first else seq <= b.seq):
                hit = m.log_time_ns
                if first:
                    break
        if hit is None:  # no cycle inside: an empty window on that side
            return (2**63 - 1) if first else -1
        return hit

    def messages(
        self, reader: LogReader, topics: Iterable[str] | None = None
    ) -> Iterator[LoggedMessage]:
        """The reader's messages inside the window, of ``topics`` and the window's topics."""
        wanted = set(topics) if topics is not None else None
        if self.topics is not None:
            wanted = set(self.topics) if wanted is None else wanted & self.topics
        lo, hi = self.resolve(reader) if not self.is_all else (None, None)
        for m in reader.messages(wanted):
            if lo is not None and m.log_time_ns < lo:
                continue
            if hi is not None and m.log_time_ns > hi:
                continue
            yield m


def add_window_arguments(p: argparse.ArgumentParser) -> None:
    """``--start``, ``--end`` and ``--topics``, the same on every command that reads a log."""
    p.add_argument(
        "--start",
        metavar="T|seq:N",
        help="begin at T seconds from the run's first message, or at cycle N (seq:N)",
    )
    p.add_argument("--end", metavar="T|seq:N", help="end at T seconds, or at cycle N (inclusive)")
    p.add_argument(
        "--topics",
        metavar="LIST",
        help=f"comma-separated topics to read (default all: {', '.join(TOPICS)})",
    )


def open_run(path: str | Path) -> LogReader:
    """The log at ``path``; a part of a rotated set opens the whole set as one run."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such log")
    parts = parts_of(p)
    return PartsReader(parts) if len(parts) > 1 else LogReader(p)
