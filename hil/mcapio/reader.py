"""Reading logs back, finished or not, and recovering a killed run's file.

A finished file is read with the ``mcap`` library's reader. An unfinished one (the writer
was killed: no summary, maybe a torn last record) is read through :func:`salvage`, which
walks the records from the start, keeps every complete record and every chunk whose CRC
checks, and stops at the first torn one. :func:`recover` writes what salvage found to a new,
valid MCAP. Every reader in this project opens files through :class:`LogReader`, so a killed
run's log reads instead of failing.
"""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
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
            lines.append(f"  {self.chunks_bad} chunks failed their CRC or decompression (skipped)")
        lines.extend(f"  {n}" for n in self.notes)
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


def salvage(path: str | Path, report: SalvageReport | None = None) -> Iterator[object]:
    """Every complete top-level record of ``path`` in file order; chunks broken up.

    Yields Header, Schema, Channel, Message, Metadata and Attachment records. Fills
    ``report`` as it goes (complete once the generator is exhausted).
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
        pos = report.good_bytes = 8
        while pos + 9 <= size:
            opcode, length = _OPHEAD.unpack(f.read(9))
            if pos + 9 + length > size:
                report.torn_record = _opname(opcode)
                if opcode == Opcode.CHUNK:
                    head = f.read(_CHUNK_TIMES.size)
                    if len(head) == _CHUNK_TIMES.size:
                        start, end, _, _ = _CHUNK_TIMES.unpack(head)
                        report.torn_chunk_span_ns = (start, end)
                break
            body = f.read(length)
            pos += 9 + length
            report.good_bytes = pos
            if opcode == Opcode.FOOTER:
                report.complete = f.read(8) == MAGIC
                if report.complete:
                    report.good_bytes = pos + 8
                break
            if opcode == Opcode.MESSAGE:
                yield from _messages([Message.read(_stream(body), length)], report)
                continue
            reader = _READERS.get(opcode)
            if reader is None:
                continue  # indexes, statistics, data end: rebuilt by the writer
            rec = reader(_stream(body))
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:  # CRC or decompression failure: skip, keep going
                    report.chunks_bad += 1
                    report.notes.append(f"chunk at byte {pos - 9 - length} skipped: {exc}")
                    continue
                report.chunks_ok += 1
                yield from _messages(inner, report)
            else:
                yield from _messages([rec], report)
        else:
            if pos < size:
                report.torn_record = "record header"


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
            topic = channels.get(rec.channel_id, f"<channel {rec.channel_id}>")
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
    """Write every complete record of ``path`` to a valid MCAP ``out``; report what was lost."""
    out = Path(out) if out is not None else recovered_path(path)
    if Path(out).resolve() == Path(path).resolve():
        raise ValueError("recover: OUT must differ from FILE")
    report = SalvageReport(str(path))
    mode = "wb" if overwrite else "xb"
    with open(out, mode) as f:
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
                writer.add_attachment(
                    rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                )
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
        """Schema/Channel/Message/Metadata records, from the library or from salvage."""
        if self.complete:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                if summary is not None:
                    yield from summary.schemas.values()
                    yield from summary.channels.values()
                yield from reader.iter_metadata()
                if not with_messages:
                    return
                for _schema, _channel, message in reader.iter_messages(log_time_order=False):
                    yield message
            return
        self.report = SalvageReport(str(self.path))
        yield from salvage(self.path, self.report)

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
                out[rec.topic] = (s.name, json.loads(s.data)) if s else ("", {})
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """name -> key/value metadata (a later record of the same name wins)."""
        return {
            rec.name: dict(rec.metadata)
            for rec in self._records(with_messages=False)
            if isinstance(rec, Metadata)
        }


def read_records(path: str | Path, topic: str) -> list[dict]:
    """All decoded records of ``topic`` in ``path`` (finished or killed)."""
    return list(LogReader(path).records(topic))
