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
counted in ``MCAPReader.skipped``, with one warning; a file that is no MCAP at all is a
``ValueError`` naming it, and under ``python -m can.player``, which catches nothing, one line
on stderr and status 2 instead of a traceback).

They follow python-can's conventions for binary formats (``can.io.generic``, as BLF does),
checked by python-can's own reader/writer battery (tests/test_can_plugin_battery.py): a path
or a binary file object; a path is overwritten; ``stop()`` (or leaving the ``with`` block)
closes the file, opened or given; ``file_size()``; ``.mcap.gz`` through python-can's gzip
wrapper. ``append=True`` appends by rewriting (an MCAP file ends with its index): see
:class:`MCAPWriter`.
"""

from __future__ import annotations

import io
import logging
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import can
from can.io.generic import BinaryIOMessageReader, BinaryIOMessageWriter

from hil.mcapio.topics import CAN_RX as RX_TOPIC
from hil.mcapio.topics import CAN_TX as TX_TOPIC
from hil.mcapio.topics import FRAME_TOPICS

if TYPE_CHECKING:  # imported by the writer: the loop's frame_record needs no mcap
    from hil.mcapio.filewriter import McapFile

log = logging.getLogger("hil.mcapio")
#: `python -m can.player` on a file that is no MCAP: one line on stderr and this status (bad
#: input, as the hil commands' status 2)
EXIT_BAD_FILE = 2


def frame_record(msg: can.Message, direction: str | None = None) -> dict:
    """The /can/rx or /can/tx record of ``msg`` (direction default: from ``msg.is_rx``);
    ``channel`` as the schema declares it: a string, omitted when the frame has none."""
    rec = {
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
    }
    channel = msg.channel
    if isinstance(channel, str):
        rec["channel"] = channel
    elif isinstance(channel, int) and not isinstance(channel, bool):
        rec["channel"] = str(channel)
        rec["channel_is_int"] = True  # python-can's channel 0 reads back as 0, not "0"
    return rec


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
        channel=int(rec["channel"]) if rec.get("channel_is_int") else rec.get("channel"),
    )


class MCAPWriter(BinaryIOMessageWriter):
    """python-can writer for ``.mcap``: each frame on /can/rx or /can/tx, JSON, zstd chunks.

    Writes in the caller's thread (``can.logger`` has no real-time loop to protect); a
    chunk is flushed at least every ``flush_interval_s`` so a killed logger loses at most
    that much. ``log_time`` is the frame's timestamp (epoch ns for socketcan).

    ``file``: a path (created or overwritten) or a binary file object open for writing;
    ``stop()`` writes the index and closes either. ``append=True`` (a path only) keeps an
    existing finished CAN log's frames and metadata: they are copied into a file beside it
    (``x.mcap`` -> ``x.append-tmp.mcap``), new frames follow, and ``stop()`` renames that over
    ``x.mcap``. Until then ``x.mcap`` is untouched; a killed append leaves its frames, old and
    new, in ``x.append-tmp.mcap`` (it reads like any killed log). A missing or empty file is
    simply written. A file with other topics (a daemon log), attachments, or not finished or
    damaged (``hil log recover`` it first) is refused with ``ValueError``.
    """

    def __init__(
        self,
        file: str | os.PathLike[str] | BinaryIO,
        append: bool = False,
        *,
        compression: str = "zstd",
        flush_interval_s: float = 0.5,
        **kwargs: Any,
    ) -> None:
        base = _append_base(file) if append else None
        self._replaces = base
        super().__init__(_append_tmp(base) if base else file, mode="xb" if base else "wb")
        self._stopped = False
        try:
            self._start(base, compression, float(flush_interval_s))
        except BaseException:  # a refused append, or Ctrl-C during the copy: nothing left
            if base is not None:
                self.file.close()
                Path(self.file.name).unlink(missing_ok=True)
            raise

    def _start(self, base: Path | None, compression: str, flush_interval_s: float) -> None:
        """Header, the appended file's metadata and frames if any, then this writer's own."""
        from hil.mcapio.filewriter import McapFile

        self._mf = McapFile(self.file, compression=compression, flush_interval_s=flush_interval_s)
        if base is not None:
            _copy_can_log(base, self._mf)
        self._mf.add_metadata("hil", _writer_metadata())  # after the copied ones: it wins
        self._mf.flush()  # header and metadata on disk at once: the file is "open" to others

    def on_message_received(self, msg: can.Message) -> None:
        t = int(msg.timestamp * 1e9) if msg.timestamp > 0 else time.time_ns()
        self._mf.write(RX_TOPIC if msg.is_rx else TX_TOPIC, frame_record(msg), t)

    def file_size(self) -> int:
        """Bytes written (the whole file's size once stopped, copied frames included)."""
        return self._mf.tell()

    def stop(self) -> None:
        """Write the index and footer, close the file; an append then replaces the old file."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self._mf.finish()
        finally:
            super().stop()
        if self._replaces is not None:
            shutil.copymode(self._replaces, self.file.name)
            os.replace(self.file.name, self._replaces)


def _append_base(file: str | os.PathLike[str] | BinaryIO) -> Path | None:
    """The existing file an ``append=True`` writer rewrites (None: nothing to keep)."""
    if not isinstance(file, str | os.PathLike):
        raise ValueError(
            "append=True needs a path for .mcap (the file is rewritten and renamed into "
            f"place), not a file object ({type(file).__name__})"
        )
    path = Path(file)
    if not path.exists() or path.stat().st_size == 0:
        return None
    return path


def _append_tmp(base: Path) -> Path:
    tmp = base.with_name(f"{base.stem}.append-tmp{base.suffix}")  # still opens as .mcap
    if tmp.exists():
        raise FileExistsError(
            f"{tmp} exists: an earlier append to {base} was interrupted and that file holds "
            "its frames; read or `hil log recover` it, then remove it, and append again"
        )
    return tmp


def _copy_can_log(base: Path, mf: McapFile) -> None:
    """Every metadata record and /can/* message of the finished CAN log ``base`` into ``mf``."""
    from hil.mcapio.reader import LogReader, salvage

    log = LogReader(base)
    if not log.complete:
        raise ValueError(
            f"append=True: {base} is not finished (a killed writer); `hil log recover {base}` "
            "writes its intact frames to a finished file to append to"
        )
    _refuse_non_can_records(base, list(salvage(base, with_messages=False)), mf)
    for m in log.messages():
        try:
            mf.write(m.topic, m.record(), m.log_time_ns, m.publish_time_ns)
        except ValueError:  # not JSON: kept as it was
            mf.write_encoded(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    damage = log.report
    if damage is not None and (damage.chunks_bad or damage.bad_records):
        raise ValueError(
            f"append=True: the file is damaged (`hil log recover` it first):\n{damage.summary()}"
        )


def _refuse_non_can_records(base: Path, records: list[object], mf: McapFile) -> None:
    """Raise on a channel that is not /can/* or an attachment; copy the metadata records."""
    from mcap.records import Attachment, Channel, Metadata

    others = sorted({r.topic for r in records if isinstance(r, Channel)} - FRAME_TOPICS)
    if others:
        raise ValueError(
            f"append=True: {base} has topics {', '.join(others)} besides /can/rx and /can/tx: "
            "the .mcap writer appends only to a CAN log; write a new file"
        )
    if any(isinstance(r, Attachment) for r in records):
        raise ValueError(f"append=True: {base} has attachments, which the writer cannot copy")
    for r in records:
        if isinstance(r, Metadata):
            mf.add_metadata(r.name, dict(r.metadata))


class MCAPReader(BinaryIOMessageReader):
    """python-can reader for ``.mcap``: every /can/rx and /can/tx frame in file order.

    ``file``: a path or a binary file object open for reading (from its start), closed by
    ``stop()``. A file object that is not a plain file on disk (gzip, a pipe, BytesIO) is
    first copied to a temporary file (removed by ``stop()``): MCAP is read through its index.
    """

    def __init__(
        self,
        file: str | os.PathLike[str] | BinaryIO,
        *,
        topics: tuple[str, ...] = (RX_TOPIC, TX_TOPIC),
        **kwargs: Any,
    ) -> None:
        from hil.mcapio.reader import LogReader

        super().__init__(file, mode="rb")
        self._spool: Any = None
        path = _disk_path(self.file)
        if path is None:
            self._spool = tempfile.NamedTemporaryFile(prefix="hil-mcap-", suffix=".mcap")  # noqa: SIM115 (closed in stop())
            shutil.copyfileobj(self.file, self._spool)
            self._spool.flush()
            path = Path(self._spool.name)
        self._name = str(getattr(self.file, "name", path))
        self._log = LogReader(path)
        self._topics = topics
        self.skipped = 0  # bad /can records skipped (a warning for the first)

    def __iter__(self) -> Iterator[can.Message]:
        try:
            yield from self._frames()
        except ValueError as exc:  # the reader's one refusal: not an MCAP file
            if _under_can_player():
                print(f"python -m can.player: {exc}", file=sys.stderr)
                raise SystemExit(EXIT_BAD_FILE) from None
            raise

    def _frames(self) -> Iterator[can.Message]:
        for m in self._log.messages(self._topics):
            try:
                msg = frame_from_record(m.record())
            except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
                self.skipped += 1
                if self.skipped == 1:
                    log.warning(
                        "%s: bad %s record (seq %d) skipped: %s: %s; later bad records are "
                        "skipped without a warning",
                        self._name, m.topic, m.sequence, type(exc).__name__, exc,
                    )  # fmt: skip
                continue
            yield msg

    def stop(self) -> None:
        """Close the file (opened or given) and the temporary copy, if any."""
        super().stop()
        if self._spool is not None:
            self._spool.close()


def _under_can_player() -> bool:
    """True when python-can's player runs this reader (`python -m can.player`): its main
    catches nothing, so a file it cannot read would end in a traceback."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return getattr(spec, "name", None) == "can.player"


def _disk_path(f: BinaryIO) -> Path | None:
    """The path of ``f`` if it is a plain file on disk read from its start (no copy needed)."""
    if not isinstance(f, io.BufferedReader | io.BufferedRandom | io.FileIO):
        return None
    name = getattr(f, "name", None)
    try:
        if not isinstance(name, str) or f.tell() != 0:
            return None
        on_disk, opened = os.stat(name), os.fstat(f.fileno())
    except (OSError, ValueError):
        return None
    same = (on_disk.st_dev, on_disk.st_ino) == (opened.st_dev, opened.st_ino)
    return Path(name) if same else None


def _writer_metadata() -> dict[str, str]:
    return {"writer": "python-can plugin hil.mcapio.can_plugin.MCAPWriter", **_versions()}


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
