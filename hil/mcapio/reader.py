"""Reading logs back, finished or not, and recovering a killed run's file.

A finished file is read with the ``mcap`` library's reader. An unfinished one (the writer
was killed: no summary, maybe a torn last record) is read through :func:`salvage`, which
walks the records from the start, keeps every complete record and every chunk whose CRC
checks, and stops at the first torn one. :func:`recover` writes what salvage found to a new,
valid MCAP. Every reader in this project opens files through :class:`LogReader`, so a killed
run's log reads instead of failing.
"""

from __future__ import annotations

import contextlib
import io
import json
import mmap
import os
import struct
import tempfile
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from hil.mcapio import schemas

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_OPHEAD = struct.Struct("<BQ")
_FOOTER_TAIL = 1 + 8 + 20 + len(MAGIC)  # footer record + closing magic
_CHUNK_TIMES = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_U64 = struct.Struct("<Q")
#: a Message Index record's body head: channel id, byte length of its (log time, offset) entries
_INDEX_LENGTH = struct.Struct("<HI")


@dataclass
class LoggedMessage:
    """One message: topic, times (ns), the channel's per-message sequence, and the record."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    schema_name: str = ""

    def record(self, *, keep_flag: bool = False) -> dict:
        """The JSON record with NaN/inf restored (``keep_flag`` keeps the ``nonfinite`` map)."""
        return schemas.decode(self.data, keep_flag=keep_flag)


@dataclass
class SalvageReport:
    """What :func:`salvage` found in a file."""

    path: str
    file_bytes: int = 0
    complete: bool = False  # summary, footer and closing magic present
    good_bytes: int = 0  # end of the last complete record
    chunks_ok: int = 0
    chunks_bad: int = 0
    messages: dict[str, int] = field(default_factory=dict)
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    torn_record: str = ""  # opcode name of the torn tail record, if any
    torn_chunk_span_ns: tuple[int, int] | None = None  # log times the torn chunk held
    bad_records: int = 0  # records skipped: did not parse, or a message of no known channel
    orphan_messages: int = 0  # of those, messages whose channel the file does not define
    skipped_bytes: int = 0  # bytes passed over to resynchronise after a bad record length
    messages_lost: dict[str, int] = field(default_factory=dict)  # in skipped chunks (by index)
    indexed: bool = False  # read through the summary's chunk index (a finished file)
    notes: list[str] = field(default_factory=list)
    topics: dict[int, str] = field(default_factory=dict, repr=False)  # channel id -> topic

    @property
    def lost_bytes(self) -> int:
        return self.file_bytes - self.good_bytes

    def summary(self) -> str:
        total = sum(self.messages.values())
        lines = [
            f"{self.path}: {'finished' if self.complete else 'unfinished'} MCAP, "
            f"{self.file_bytes} bytes, {total} messages in {self.chunks_ok} complete chunks",
        ]
        if self.first_log_time_ns is not None and self.last_log_time_ns is not None:
            span = (self.last_log_time_ns - self.first_log_time_ns) / 1e9
            lines.append(f"  messages span {span:.3f} s of log time")
        if not self.complete:
            lines.append(f"  lost: {self.lost_bytes} bytes at the end of the file")
            if self.torn_record:
                lines.append(f"  torn last record: {self.torn_record}")
            if self.torn_chunk_span_ns:
                a, b = self.torn_chunk_span_ns
                lines.append(f"  the torn chunk held {(b - a) / 1e9:.3f} s of messages (lost)")
            lines.append(
                "  messages still in the writer's memory when it died are gone too "
                "(at most one flush interval, 0.5 s by default)"
            )
        if self.chunks_bad:
            lines.append(
                f"  {self.chunks_bad} chunk{'s' if self.chunks_bad != 1 else ''} failed their "
                "CRC, decompression or framing (skipped)"
            )
        if self.messages_lost:
            per = ", ".join(f"{t} {n}" for t, n in sorted(self.messages_lost.items()))
            lines.append(f"  lost with them: {sum(self.messages_lost.values())} messages ({per})")
        if self.bad_records:
            orphans = f", {self.orphan_messages} of them messages of no known channel"
            lines.append(
                f"  {self.bad_records} records skipped (did not parse"
                f"{orphans if self.orphan_messages else ''})"
            )
        if self.skipped_bytes:
            lines.append(
                f"  {self.skipped_bytes} bytes skipped to the next intact chunk (or the footer)"
            )
        lines.extend(f"  {n}" for n in self.notes[:20])
        return "\n".join(lines)


_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.METADATA: Metadata.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.FOOTER: Footer.read,
}


def is_complete(path: str | Path) -> bool:
    """True when the file ends with a footer and the closing magic (a finished write)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < len(MAGIC) * 2 + _FOOTER_TAIL:
            return False
        f.seek(size - _FOOTER_TAIL)
        tail = f.read(_FOOTER_TAIL)
    return tail[-8:] == MAGIC and tail[0] == Opcode.FOOTER


def salvage(
    path: str | Path, report: SalvageReport | None = None, *, with_messages: bool = True
) -> Iterator[object]:
    """Every intact top-level record of ``path`` in file order; chunks broken up.

    Yields Header, Schema, Channel, Message, Metadata and Attachment records. A finished
    file whose summary is intact is read through its chunk index (a bad chunk, even one
    whose length field is broken, is skipped and its messages counted as lost); any other
    file is walked record by record: a chunk failing its CRC or decompression and a record
    that does not parse are skipped, and a record length running past the end of the file
    resynchronises at the next intact chunk (or is the torn tail). Fills ``report`` as it
    goes (complete once the generator is exhausted). ``with_messages`` False skips the
    chunks of an indexed read (channels and metadata only).
    """
    report = report if report is not None else SalvageReport(str(path))
    report.path = str(path)
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = report.file_bytes = f.tell()
        f.seek(0)
        head = f.read(8)
        if head != MAGIC:
            if MAGIC.startswith(head):  # killed before its header was written: empty, not bad
                report.torn_record = "magic"
                report.good_bytes = 0
                return
            raise ValueError(f"{path}: not an MCAP file (bad magic)")
        finished = is_complete(path)
        summary = _summary(f) if finished else None
        if summary is not None:
            yield from _indexed(f, size, summary, report, with_messages)
            return
        if finished:
            report.notes.append("no intact summary (index, CRC checked): read record by record")
        yield from _walk(f, size, report)


def _summary(f) -> object | None:
    """The summary of a finished file, or None when it cannot be read (then: walk)."""
    from mcap.reader import SeekingReader

    try:
        if not _summary_crc_ok(f):  # the mcap library does not check it: a damaged index
            return None
        f.seek(0)
        summary = SeekingReader(f, validate_crcs=True).get_summary()
    except Exception:
        return None
    stats = summary.statistics if summary is not None else None
    if summary is None or (stats and stats.chunk_count != len(summary.chunk_indexes)):
        return None
    return summary


def _summary_crc_ok(f) -> bool:
    """The footer's summary CRC (0: none written) matches the summary section: the bytes from
    summary_start up to and including the footer's summary_offset_start field."""
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(size - _FOOTER_TAIL + 9)
    summary_start, _offsets, crc = struct.unpack("<QQI", f.read(20))
    crc_at = size - len(MAGIC) - 4
    if crc == 0:
        return True
    if not len(MAGIC) <= summary_start <= size - _FOOTER_TAIL:
        return False
    f.seek(summary_start)
    return zlib.crc32(f.read(crc_at - summary_start)) == crc


def _read_at(f, offset: int, length: int) -> tuple[int, bytes]:
    f.seek(offset)
    raw = f.read(length)
    if len(raw) < 9:
        raise ValueError("record beyond the end of the file")
    opcode, n = _OPHEAD.unpack_from(raw)
    if 9 + n != len(raw):
        raise ValueError(f"record length {n} does not match the index ({length - 9})")
    return opcode, raw[9:]


def _indexed(f, size: int, summary, report: SalvageReport, with_messages: bool) -> Iterator[object]:
    report.indexed = True
    header = _header(f, size, report)
    if header is not None:
        yield header
    yield from _messages(summary.schemas.values(), report)
    yield from _messages(summary.channels.values(), report)
    items: list[tuple[int, int, object]] = []
    if with_messages:
        items += [(ci.chunk_start_offset, 0, ci) for ci in summary.chunk_indexes]
    items += [(mi.offset, 1, mi) for mi in summary.metadata_indexes]
    items += [(ai.offset, 2, ai) for ai in summary.attachment_indexes]
    items.sort(key=lambda x: x[0])
    lost: dict[int, int] = {}
    for offset, kind, idx in items:
        try:
            if kind == 0:
                opcode, body = _read_at(f, offset, idx.chunk_length)
                if opcode != Opcode.CHUNK:
                    raise ValueError(f"{_opname(opcode)} where the index has a chunk")
                inner = breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
            else:
                opcode, body = _read_at(f, offset, idx.length)
                rec = _READERS[Opcode.METADATA if kind == 1 else Opcode.ATTACHMENT](_stream(body))
        except Exception as exc:
            if kind == 0:
                report.chunks_bad += 1
                for cid, n in _index_counts(f, idx, size).items():
                    lost[cid] = lost.get(cid, 0) + n
                report.notes.append(f"chunk at byte {offset} skipped: {type(exc).__name__}: {exc}")
            else:
                report.bad_records += 1
                report.notes.append(f"record at byte {offset} skipped: {type(exc).__name__}: {exc}")
            continue
        if kind == 0:
            report.chunks_ok += 1
            yield from _messages(inner, report)
        else:
            yield from _messages([rec], report)
    if lost:
        report.messages_lost = {
            report.topics.get(cid, f"<channel {cid}>"): n for cid, n in sorted(lost.items())
        }
    report.complete = True
    report.good_bytes = size


def _header(f, size: int, report: SalvageReport) -> Header | None:
    """The header record after the magic, or None (counted, noted) when it is damaged: its
    length is read from the file, so it is checked against the file's size first."""
    f.seek(len(MAGIC))
    head = f.read(9)
    problem = "too short"
    if len(head) == 9:
        opcode, n = _OPHEAD.unpack(head)
        problem = f"{_opname(opcode)}, length {n}"
        if opcode == Opcode.HEADER and len(MAGIC) + 9 + n <= size:
            try:
                return Header.read(_stream(f.read(n)))
            except Exception as exc:
                problem = f"{type(exc).__name__}: {exc}"
    report.bad_records += 1
    report.notes.append(f"header record at byte {len(MAGIC)} skipped ({problem})")
    return None


def _index_counts(f, ci, size: int) -> dict[int, int]:
    """channel id -> messages a chunk held, from its message index records (after it).

    Only a record's head and its entries' length are read, each checked against the file's
    ``size`` first: a damaged length is never used as a read size (one was 2^62 bytes: a
    MemoryError found by the long fuzz profile)."""
    out: dict[int, int] = {}
    for cid, offset in ci.message_index_offsets.items():
        try:
            f.seek(offset)
            opcode, n = _OPHEAD.unpack(f.read(9))
            if opcode != Opcode.MESSAGE_INDEX or n < 6 or offset + 9 + n > size:
                continue
            _, length = _INDEX_LENGTH.unpack(f.read(6))
            if 6 + length <= n:
                out[cid] = length // 16
        except (struct.error, OSError):
            continue
    return out


def _walk(f, size: int, report: SalvageReport) -> Iterator[object]:
    """Record by record from byte 8 (an unfinished file, or a finished one without summary)."""
    footer_at = size - _FOOTER_TAIL if is_complete(f.name) else None  # a finished file's
    pos = report.good_bytes = 8
    f.seek(pos)
    while pos + 9 <= size:
        opcode, length = _OPHEAD.unpack(f.read(9))
        lost = pos + 9 + length > size or not 0 < opcode <= _MAX_OPCODE  # framing lost
        if opcode == Opcode.FOOTER and not lost:  # a footer is followed by the magic
            f.seek(pos + 9 + length)
            lost = f.read(8) != MAGIC
            f.seek(pos + 9)
        if lost:
            nxt = _next_chunk(f, pos + 1, size)
            what = "the chunk"
            if nxt is None and footer_at is not None and pos < footer_at:
                nxt, what = footer_at, "the footer"  # the middle is lost, the end is not
            if nxt is not None:
                report.skipped_bytes += nxt - pos
                report.notes.append(
                    f"bad {_opname(opcode)} record at byte {pos} (length {length}): "
                    f"resumed at {what} at byte {nxt}"
                )
                pos = nxt
                f.seek(pos)
                continue
            report.torn_record = _opname(opcode)
            if opcode == Opcode.CHUNK:
                f.seek(pos + 9)
                head = f.read(_CHUNK_TIMES.size)
                if len(head) == _CHUNK_TIMES.size:
                    start, end, _, _ = _CHUNK_TIMES.unpack(head)
                    report.torn_chunk_span_ns = (start, end)
            break
        body = f.read(length)
        start_pos = pos
        pos += 9 + length
        report.good_bytes = pos
        if opcode == Opcode.FOOTER:
            report.complete = f.read(8) == MAGIC
            if report.complete:
                report.good_bytes = pos + 8
            break
        reader = Message.read if opcode == Opcode.MESSAGE else _READERS.get(opcode)
        if reader is None:
            continue  # indexes, statistics, data end: rebuilt by the writer
        try:
            rec = (
                reader(_stream(body), length) if opcode == Opcode.MESSAGE else reader(_stream(body))
            )
        except Exception as exc:  # a record that does not parse (zero length, garbage)
            report.bad_records += 1
            report.notes.append(
                f"{_opname(opcode)} record at byte {start_pos} skipped: {type(exc).__name__}: {exc}"
            )
            continue
        if isinstance(rec, Chunk):
            try:
                inner = breakup_chunk(rec, validate_crc=True)
            except Exception as exc:  # CRC or decompression failure: skip, keep going
                report.chunks_bad += 1
                report.notes.append(f"chunk at byte {start_pos} skipped: {exc}")
                continue
            report.chunks_ok += 1
            yield from _messages(inner, report)
        else:
            yield from _messages([rec], report)
    else:
        if pos < size:
            report.torn_record = "record header"


_COMPRESSIONS = (b"", b"zstd", b"lz4")
#: the highest opcode the MCAP spec defines (DATA_END); anything above: the framing is lost
_MAX_OPCODE = max(Opcode)


def _next_chunk(f, start: int, size: int) -> int | None:
    """The offset of the next intact chunk record at or after ``start`` (its framing and
    CRC check), or None."""
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        at = start
        while True:
            at = mm.find(b"\x06", at, size)
            if at < 0 or at + 9 + 36 > size:
                return None
            length = _U64.unpack_from(mm, at + 1)[0]
            if at + 9 + length <= size and length >= 36:
                clen = struct.unpack_from("<I", mm, at + 9 + 28)[0]
                if clen <= 4 and bytes(mm[at + 9 + 32 : at + 9 + 32 + clen]) in _COMPRESSIONS:
                    try:
                        chunk = Chunk.read(_stream(bytes(mm[at + 9 : at + 9 + length])))
                        breakup_chunk(chunk, validate_crc=True)
                        return at
                    except Exception:
                        pass
            at += 1


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"opcode {opcode:#x}"


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _messages(records: Iterable[object], report: SalvageReport) -> Iterator[object]:
    channels = report.topics
    for rec in records:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            topic = channels.get(rec.channel_id)
            if topic is None:  # its channel record is damaged or gone: unusable, counted
                report.bad_records += 1
                report.orphan_messages += 1
                if report.orphan_messages == 1:
                    report.notes.append(
                        f"messages of channel {rec.channel_id}, which the file does not "
                        "define, skipped"
                    )
                continue
            report.messages[topic] = report.messages.get(topic, 0) + 1
            t = rec.log_time
            if report.first_log_time_ns is None or t < report.first_log_time_ns:
                report.first_log_time_ns = t
            if report.last_log_time_ns is None or t > report.last_log_time_ns:
                report.last_log_time_ns = t
        yield rec


def recovered_path(path: str | Path) -> Path:
    """``x.mcap`` -> ``x.recovered.mcap`` beside it."""
    p = Path(path)
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.name
    return p.with_name(stem + ".recovered.mcap")


def recover(
    path: str | Path, out: str | Path | None = None, *, overwrite: bool = False
) -> SalvageReport:
    """Write every intact record of ``path`` to a valid MCAP ``out``; report what was lost.

    The output is written to a temporary file beside ``out`` and renamed into place when
    done: a failed recover leaves nothing behind (and an older ``out`` as it was). ``out``
    that is ``path`` itself (also through a hard or symbolic link) is refused (ValueError);
    an existing ``out`` without ``overwrite`` raises FileExistsError.
    """
    src = Path(path)
    out = Path(out) if out is not None else recovered_path(src)
    if out.resolve() == src.resolve() or (out.exists() and os.path.samefile(out, src)):
        raise ValueError(f"recover: OUT {out} is the same file as FILE {src}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"recover: {out} exists")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    tmp = Path(tmp_name)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            report = _write_recovered(src, f)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, out)
        else:
            os.link(tmp, out)  # never replaces a file that appeared meanwhile
            tmp.unlink()
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return report


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_recovered(path: Path, f) -> SalvageReport:
    report = SalvageReport(str(path))
    writer: Writer | None = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    pending_schemas: dict[int, Schema] = {}
    for rec in salvage(path, report):
        if isinstance(rec, Header):
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(profile=rec.profile, library=rec.library)
            continue
        if writer is None:  # a header is always first; be tolerant anyway
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start()
        if isinstance(rec, Schema):
            if rec.id not in schema_ids:
                pending_schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            if rec.id in channel_ids:
                continue
            sid = 0
            if rec.schema_id:
                if rec.schema_id not in schema_ids and rec.schema_id in pending_schemas:
                    s = pending_schemas[rec.schema_id]
                    schema_ids[s.id] = writer.register_schema(s.name, s.encoding, s.data)
                sid = schema_ids.get(rec.schema_id, 0)
            channel_ids[rec.id] = writer.register_channel(
                rec.topic, rec.message_encoding, sid, dict(rec.metadata)
            )
        elif isinstance(rec, Message):
            cid = channel_ids.get(rec.channel_id)
            if cid is None:
                continue
            writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
        elif isinstance(rec, Metadata):
            writer.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
    if writer is None:
        writer = Writer(f)
        writer.start()
    writer.add_metadata(
        "hil.recovered",
        {
            "source": str(path),
            "source_complete": json.dumps(report.complete),
            "lost_bytes": str(report.lost_bytes),
            "messages": json.dumps(report.messages),
            "chunks_ok": str(report.chunks_ok),
            "chunks_bad": str(report.chunks_bad),
            "messages_lost": json.dumps(report.messages_lost),
            "bad_records": str(report.bad_records),
            "skipped_bytes": str(report.skipped_bytes),
        },
    )
    writer.finish()
    return report


class LogReader:
    """A log file, finished or not: topics, schemas, metadata and messages in file order."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.complete = is_complete(self.path)
        self.report: SalvageReport | None = None

    def _records(self, with_messages: bool = True) -> Iterator[object]:
        """Schema/Channel/Message/Metadata records through :func:`salvage` (a finished file
        through its chunk index; a bad chunk is skipped and reported in ``self.report``)."""
        report = SalvageReport(str(self.path))
        if with_messages:
            self.report = report
        yield from salvage(self.path, report, with_messages=with_messages)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LoggedMessage]:
        """Messages (of ``topics``, default all) in the order they were written."""
        wanted = set(topics) if topics is not None else None
        channels: dict[int, Channel] = {}
        schema_names: dict[int, str] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                schema_names[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (wanted is not None and ch.topic not in wanted):
                    continue
                yield LoggedMessage(
                    ch.topic,
                    rec.log_time,
                    rec.publish_time,
                    rec.sequence,
                    rec.data,
                    schema_names.get(ch.schema_id, ""),
                )

    def records(self, topic: str, *, keep_flag: bool = False) -> Iterator[dict]:
        """The decoded records of one topic, in order."""
        for m in self.messages([topic]):
            yield m.record(keep_flag=keep_flag)

    def by_seq(self, topic: str) -> dict[int, dict]:
        """seq -> record for a seq-keyed topic (/hil/cycle, /plant/state), to merge by seq;
        a repeated seq keeps the last record."""
        return {r["seq"]: r for r in self.records(topic) if isinstance(r.get("seq"), int)}

    def by_topic(self) -> dict[str, list[dict]]:
        """All decoded records, grouped by topic (small files, tests, reports)."""
        out: dict[str, list[dict]] = {}
        for m in self.messages():
            out.setdefault(m.topic, []).append(m.record())
        return out

    def channels(self) -> dict[str, tuple[str, dict]]:
        """topic -> (schema name, JSON Schema)."""
        schemas_by_id: dict[int, Schema] = {}
        out: dict[str, tuple[str, dict]] = {}
        for rec in self._records(with_messages=False):
            if isinstance(rec, Schema):
                schemas_by_id[rec.id] = rec
            elif isinstance(rec, Channel) and rec.topic not in out:
                s = schemas_by_id.get(rec.schema_id)
                out[rec.topic] = (s.name, _schema_json(s.data)) if s else ("", {})
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """name -> key/value metadata (a later record of the same name wins)."""
        return {
            rec.name: dict(rec.metadata)
            for rec in self._records(with_messages=False)
            if isinstance(rec, Metadata)
        }


class PartsReader(LogReader):
    """A rotated run's parts (:mod:`hil.mcapio.parts`) read as one log: messages of every
    part in order, each part opened like :class:`LogReader` (finished or killed). Channels and
    metadata come from the first part (every part carries the run's)."""

    def __init__(self, paths: Iterable[str | Path]) -> None:
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise ValueError("PartsReader needs at least one file")
        super().__init__(self.paths[0])
        self.parts = [LogReader(p) for p in self.paths]
        self.complete = all(r.complete for r in self.parts)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LoggedMessage]:
        wanted = None if topics is None else list(topics)
        for part in self.parts:
            yield from part.messages(wanted)


def parts_of(path: str | Path) -> list[Path]:
    """Every part of the run ``path`` belongs to, in order (``[path]`` for a log that was not
    rotated); parts are taken from ``-part000`` on while they exist."""
    from hil.mcapio.parts import is_part, part_path, run_first_part

    p = Path(path)
    if not is_part(p):
        return [p]
    first = run_first_part(p)
    out = []
    while (q := part_path(first, len(out))).exists():
        out.append(q)
    return out


def _schema_json(data: bytes) -> dict:
    """A schema record's JSON Schema, or {} when it does not parse (a damaged record outside
    any chunk has no CRC: its topic's messages still read)."""
    try:
        schema = json.loads(data)
    except ValueError:
        return {}
    return schema if isinstance(schema, dict) else {}


def read_records(path: str | Path, topic: str) -> list[dict]:
    """All decoded records of ``topic`` in ``path`` (finished or killed)."""
    return list(LogReader(path).records(topic))
