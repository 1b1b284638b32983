"""The writer's loop, shared by the writer process and the writer thread.

Takes queued ``(topic, log_time_ns, record)`` items (``record`` a dict, or its JSON bytes
when the producer already encoded it), writes them through :class:`McapFile`, closes a
chunk at least every ``flush_interval_s``, turns the producer's drop counter into a
/hil/events warning (never silent), and rotates to the next part file between frames
(:mod:`hil.mcapio.parts`).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path

from hil.mcapio import schemas
from hil.mcapio.filewriter import McapFile
from hil.mcapio.parts import FileSpec, Rotation, create_part
from hil.mcapio.topics import CONFIG, EVENTS

EVENT_NAME = "hil.mcapio"


class Pump:
    """Moves items from a queue into ``mf``; ``dropped`` reads the producer's drop counter.

    With ``rotation`` (and the ``spec`` every part is opened with), :meth:`handle_frame`
    starts the next part when the current one reached a limit; ``on_part(n)`` is told each
    time a part is opened (the writer process publishes it for the producer).
    """

    def __init__(
        self,
        mf: McapFile,
        dropped: Callable[[], int],
        *,
        rotation: Rotation | None = None,
        spec: FileSpec | None = None,
        on_part: Callable[[int], None] | None = None,
    ) -> None:
        if rotation is not None and spec is None:
            raise ValueError("rotation needs the FileSpec every part is opened with")
        self.mf = mf
        self._dropped = dropped
        self.reported_dropped = 0
        self._last_report = 0.0
        self.written = 0
        self.handled = 0  # queue items taken (written, or reported as bad records)
        self.bad_records = 0  # records that could not be serialised (reported as events)
        self.rotation = rotation
        self._spec = spec
        self._on_part = on_part
        self._closed_counts: dict[str, int] = {}  # records per topic in finished parts
        self._part_written = 0  # records written into the current part
        self._config_json = ""  # the latest /hil/config record, for the next part's metadata
        if on_part is not None:
            on_part(1)

    @property
    def paths(self) -> list[Path]:
        """Every part opened so far (empty without rotation: the caller knows its one file)."""
        return list(self.rotation.paths) if self.rotation is not None else []

    @property
    def counts(self) -> dict[str, int]:
        """Records written per topic, over every part."""
        out = dict(self._closed_counts)
        for topic, n in self.mf.counts.items():
            out[topic] = out.get(topic, 0) + n
        return out

    def handle_frame(self, items: list) -> None:
        """Write one frame's items, then start the next part if this one is due.

        A frame the producer encoded (JSON bytes) is written in one call; anything else,
        or a frame with a bad value, item by item (bad records become error events).
        """
        if items and type(items[0][2]) is bytes and self._write_encoded(items):
            k = len(items)
            self.handled += k
            self.written += k
            self._part_written += k
            if self.rotation is not None:
                self._keep_config(items)
        else:
            for item in items:
                self.handle(item)
        rot = self.rotation
        if rot is not None and rot.due(self.mf.tell()):
            self.rotate()

    def handle(self, item: object) -> None:
        self.handled += 1
        try:
            topic, log_time_ns, record = item  # type: ignore[misc]
            if type(record) is bytes:  # encoded by the producer
                self.mf.write_encoded(topic, record, log_time_ns)
            else:
                self.mf.write(topic, record, log_time_ns)
            if self.rotation is not None:
                self._keep_config((item,))
        except (TypeError, ValueError, OverflowError, struct.error) as exc:
            self.bad_records += 1
            t = time.time_ns()
            self.mf.write(
                EVENTS,
                schemas.event(
                    "error",
                    f"log record not written: {type(exc).__name__}: {exc}",
                    name=EVENT_NAME,
                    time_ns=t,
                ),
                t,
            )
            return
        self.written += 1
        self._part_written += 1

    def _write_encoded(self, items: list) -> bool:
        """One call for a frame of JSON bytes; False (nothing written) on a bad value."""
        try:
            self.mf.write_encoded_many(items)
        except (TypeError, ValueError, OverflowError, struct.error):
            return False
        return True

    def _keep_config(self, items) -> None:
        """Remember the latest /hil/config record: the next part's metadata carries it."""
        for topic, _t, record in items:
            if topic == CONFIG:
                data = record if type(record) is bytes else schemas.encode(record)
                self._config_json = data.decode()

    def rotate(self) -> Path:
        """Open the next part (on disk first), then finish the current one; the new path."""
        rot, spec = self.rotation, self._spec
        assert rot is not None and spec is not None
        path = rot.next_path()
        stream = create_part(path)
        old, old_written, old_index = self.mf, self._part_written, rot.index
        rot.started(path)
        try:
            mf = spec.open(stream, rot.part_record(self._config_json))
        except BaseException:
            stream.close()
            raise
        mf.on_flush = old.on_flush
        if self._on_part is not None:
            self._on_part(len(rot.paths))
        self.mf = mf
        self._part_written = 0
        # the old part: everything it holds is written; its close record names the next
        for topic, n in old.counts.items():
            self._closed_counts[topic] = self._closed_counts.get(topic, 0) + n
        extra = {"close_reason": "rotated", "part": old_index, "next": path.name}
        self._finish_file(old, old_written, extra)
        return path

    def _finish_file(self, mf: McapFile, written: int, extra: dict) -> dict:
        """The file's hil.log_close record (its own counts), summary, footer; its stream closed."""
        summary = {
            "records_written": written,
            "dropped": self._dropped(),
            "bad_records": self.bad_records,
            "counts": dict(mf.counts),
            "ended_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **extra,
        }
        mf.add_metadata("hil.log_close", summary)
        mf.finish()
        mf.close_stream()
        if mf.on_flush is not None:
            mf.on_flush()
        return summary

    def report_drops(self, force: bool = False) -> None:
        """A warning event when the drop counter moved (at most once per flush interval)."""
        total = self._dropped()
        if total == self.reported_dropped:
            return
        now = time.monotonic()
        if not force and now - self._last_report < self.mf.flush_interval_s:
            return
        new = total - self.reported_dropped
        self.reported_dropped = total
        self._last_report = now
        t = time.time_ns()
        self.mf.write(
            EVENTS,
            schemas.event(
                "warning",
                f"log queue full: dropped {new} records ({total} in total); "
                "the writer could not keep up or was stalled",
                name=EVENT_NAME,
                time_ns=t,
            ),
            t,
        )

    def disk_space_event(self, free_bytes: int) -> None:
        """A warning event: the log's file system is nearly full."""
        t = time.time_ns()
        self.mf.write(
            EVENTS,
            schemas.event(
                "warning",
                f"log disk nearly full: {free_bytes / 1e6:.1f} MB free; the log will be lost "
                "when it fills (stop the run, free space or log elsewhere)",
                name=EVENT_NAME,
                time_ns=t,
            ),
            t,
        )

    def idle(self) -> None:
        """Between batches: report drops, close a due chunk."""
        self.report_drops()
        self.mf.maybe_flush()

    def finish(self, extra: dict | None = None) -> dict:
        """Final drop report, the last file's closing metadata and summary, its stream
        closed; returns what was written over every part."""
        self.report_drops(force=True)
        mf = self.mf
        last = dict(extra or {})
        if self.rotation is not None:
            last["part"] = self.rotation.index
        self._finish_file(mf, self._part_written, last)
        summary = {
            "records_written": self.written,
            "dropped": self._dropped(),
            "bad_records": self.bad_records,
            "counts": self.counts,
            **(extra or {}),
            "bytes": mf.tell(),
        }
        if self.rotation is not None:
            summary["parts"] = [str(p) for p in self.rotation.paths]
            summary["bytes"] = sum(_size(p) for p in self.rotation.paths[:-1]) + mf.tell()
        return summary


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0
