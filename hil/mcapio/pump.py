"""The writer's loop, shared by the writer process and the writer thread.

Takes queued ``(topic, log_time_ns, record)`` items, writes them through :class:`McapFile`,
closes a chunk at least every ``flush_interval_s``, and turns the producer's drop counter
into a /hil/events warning (never silent).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

from hil.mcapio import schemas
from hil.mcapio.filewriter import McapFile
from hil.mcapio.topics import EVENTS

EVENT_NAME = "hil.mcapio"


class Pump:
    """Moves items from a queue into ``mf``; ``dropped`` reads the producer's drop counter."""

    def __init__(self, mf: McapFile, dropped: Callable[[], int]) -> None:
        self.mf = mf
        self._dropped = dropped
        self.reported_dropped = 0
        self._last_report = 0.0
        self.written = 0
        self.handled = 0  # queue items taken (written, or reported as bad records)
        self.bad_records = 0  # records that could not be serialised (reported as events)

    def handle(self, item: object) -> None:
        self.handled += 1
        try:
            topic, log_time_ns, record = item  # type: ignore[misc]
            self.mf.write(topic, record, log_time_ns)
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
        """Final drop report, closing metadata, summary; returns what was written."""
        self.report_drops(force=True)
        summary = {
            "records_written": self.written,
            "dropped": self._dropped(),
            "bad_records": self.bad_records,
            "counts": dict(self.mf.counts),
            "ended_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **(extra or {}),
        }
        self.mf.add_metadata("hil.log_close", summary)
        self.mf.finish()
        summary["bytes"] = self.mf.tell()
        return summary
