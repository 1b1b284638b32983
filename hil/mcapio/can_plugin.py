"""CAN frames in MCAP: the /can/rx and /can/tx record, and a python-can ``.mcap`` plugin.

:func:`frame_record` turns a ``can.Message`` into the record the daemon puts on /can/rx or
/can/tx (kernel timestamp, id, extended flag, dlc, data, direction, FD bits): enough to
put it back on a bus with :func:`frame_from_record`.

:class:`MCAPWriter` and :class:`MCAPReader` are registered under python-can's
``can.io.message_writer`` / ``can.io.message_reader`` entry points for ``.mcap``, so::

    python -m can.logger -i socketcan -c vcan0 -f run.mcap
    python -m can.player -i socketcan -c vcan0 run.mcap

log and play this project's files (the reader plays every /can/* frame of a daemon log, and
opens a killed file through the recovery path; a record that is not a frame is skipped and
counted in ``MCAPReader.skipped``, with one warning).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import can
from can.io.generic import MessageReader, SizedMessageWriter

from hil.mcapio.filewriter import McapFile
from hil.mcapio.topics import CAN_RX as RX_TOPIC
from hil.mcapio.topics import CAN_TX as TX_TOPIC

log = logging.getLogger("hil.mcapio")


def frame_record(msg: can.Message, direction: str | None = None) -> dict:
    """The /can/rx or /can/tx record of ``msg`` (direction default: from ``msg.is_rx``)."""
    return {
        "timestamp_s": msg.timestamp,
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id,
        "is_remote_frame": msg.is_remote_frame,
        "is_error_frame": msg.is_error_frame,
        "is_fd": msg.is_fd,
        "bitrate_switch": msg.bitrate_switch,
        "error_state_indicator": msg.error_state_indicator,
        "dlc": msg.dlc,
        "data": list(msg.data),
        "direction": direction or ("rx" if msg.is_rx else "tx"),
        "channel": msg.channel if isinstance(msg.channel, str | int) else None,
    }


def frame_from_record(rec: dict) -> can.Message:
    """The ``can.Message`` a /can/* record describes."""
    return can.Message(
        timestamp=rec.get("timestamp_s") or 0.0,
        arbitration_id=rec["arbitration_id"],
        is_extended_id=rec["is_extended_id"],
        is_remote_frame=rec.get("is_remote_frame", False),
        is_error_frame=rec.get("is_error_frame", False),
        is_fd=rec.get("is_fd", False),
        bitrate_switch=rec.get("bitrate_switch", False),
        error_state_indicator=rec.get("error_state_indicator", False),
        dlc=rec["dlc"],
        data=bytes(rec["data"]),
        is_rx=rec.get("direction", "rx") == "rx",
        channel=rec.get("channel"),
    )


class MCAPWriter(SizedMessageWriter):
    """python-can writer for ``.mcap``: each frame on /can/rx or /can/tx, JSON, zstd chunks.

    Writes in the caller's thread (``can.logger`` has no real-time loop to protect); a
    chunk is flushed at least every ``flush_interval_s`` so a killed logger loses at most
    that much. ``log_time`` is the frame's timestamp (epoch ns for socketcan).
    """

    def __init__(
        self,
        file: str | Path | BinaryIO,
        *,
        append: bool = False,
        compression: str = "zstd",
        flush_interval_s: float = 0.5,
        **kwargs: Any,
    ) -> None:
        if append:
            raise ValueError("the .mcap writer cannot append to an existing file")
        if isinstance(file, str | Path):
            self.file = open(file, "xb")  # noqa: SIM115 (closed in stop())
            self._own = True
        else:
            self.file = file
            self._own = False
        meta = {
            "hil": {"writer": "python-can plugin hil.mcapio.can_plugin.MCAPWriter", **_versions()}
        }
        self._mf = McapFile(
            self.file,
            compression=compression,
            flush_interval_s=float(flush_interval_s),
            metadata=meta,
        )
        self._stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        t = int(msg.timestamp * 1e9) if msg.timestamp > 0 else time.time_ns()
        self._mf.write(RX_TOPIC if msg.is_rx else TX_TOPIC, frame_record(msg), t)

    def file_size(self) -> int:
        return self._mf.tell()

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._mf.finish()
        if self._own:
            self.file.close()
        else:
            self.file.flush()


class MCAPReader(MessageReader):
    """python-can reader for ``.mcap``: every /can/rx and /can/tx frame in file order."""

    def __init__(
        self, file: str | Path, *, topics: tuple[str, ...] = (RX_TOPIC, TX_TOPIC), **kwargs: Any
    ) -> None:
        if not isinstance(file, str | Path):
            raise TypeError("the .mcap reader needs a file path")
        from hil.mcapio.reader import LogReader

        self._log = LogReader(file)
        self._topics = topics

        self.skipped = 0  # bad /can records skipped (a warning for the first)

    def __iter__(self) -> Iterator[can.Message]:
        for m in self._log.messages(self._topics):
            try:
                msg = frame_from_record(m.record())
            except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
                self.skipped += 1
                if self.skipped == 1:
                    log.warning(
                        "%s: bad %s record (seq %d) skipped: %s: %s; later bad records are "
                        "skipped without a warning",
                        self._log.path, m.topic, m.sequence, type(exc).__name__, exc,
                    )  # fmt: skip
                continue
            yield msg

    def stop(self) -> None:
        pass


def _versions() -> dict[str, str]:
    import platform
    import socket

    from hil import __version__

    return {
        "project_version": __version__,
        "python": platform.python_version(),
        "python_can": can.__version__,
        "host": socket.gethostname(),
    }
