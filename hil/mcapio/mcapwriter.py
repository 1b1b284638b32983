"""A lean MCAP writer for the hot path: one ``struct.pack`` per message.

The ``mcap`` library's ``Writer`` builds a dataclass and several small writes per message
(about half of the writer's time per record, measured); at the 50 000 records/s a 10x
real-time ``hil sim`` produces that is the bottleneck. This writer packs each Message record
into the open chunk's buffer in one call and keeps the per-channel message index as flat
integer arrays; every other record (header, schema, channel, chunk, indexes, statistics,
footer) is serialised with the ``mcap`` library's own record classes, and the tests read
its files back with the ``mcap`` reader.

Schema and Channel records go into the data section outside chunks as soon as they are
registered, so a chunk lost to a kill never takes the channel definitions with it.

The summary's Chunk Index records are serialised as each chunk closes and kept in a spooled
scratch file (:class:`ChunkIndexStore`): a writer that runs for days keeps its memory flat.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib
from array import array
from collections.abc import Callable, Iterable, Iterator
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_MESSAGE_HEAD = _MESSAGE.size  # the record's bytes before its data
_OP_MESSAGE = int(Opcode.MESSAGE)
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel, entries byte length


#: zstd level of the chunks: 1 wrote the `hil sim` record mix faster *and* smaller than
#: zstandard's default 3 (bench/bench_writer.py: about 1.3x the writer's throughput, 8 % fewer bytes)
ZSTD_LEVEL = 1


#: serialised Chunk Index records held in memory before they move to a scratch file (about
#: 1 700 chunks, 14 min at the default 0.5 s flush interval)
CHUNK_INDEX_SPOOL_BYTES = 256 * 1024


class ChunkIndexStore:
    """The summary's Chunk Index records, serialised when each chunk closes.

    As ``ChunkIndex`` objects they cost about 1.1 kB of memory a chunk, which grew the writer
    process by 6.4 MB an hour in the soak; serialised they take about 150 bytes, and past
    :data:`CHUNK_INDEX_SPOOL_BYTES` they go to an unnamed scratch file in ``spill_dir`` (the
    log's folder: nothing is left behind if the process dies) until :meth:`blocks` reads them
    back into the summary.
    """

    def __init__(self, spill_dir: str | None) -> None:
        self._file = tempfile.SpooledTemporaryFile(  # noqa: SIM115 (closed by close())
            max_size=CHUNK_INDEX_SPOOL_BYTES, dir=spill_dir
        )
        self.count = 0
        self.nbytes = 0

    def add(self, index: ChunkIndex) -> None:
        data = _serialised([index])
        self._file.write(data)
        self.count += 1
        self.nbytes += len(data)

    def blocks(self, size: int = 1 << 20) -> Iterator[bytes]:
        """The records in order, in blocks of at most ``size`` bytes."""
        self._file.seek(0)
        while block := self._file.read(size):
            yield block

    def close(self) -> None:
        self._file.close()


def _serialised(records: Iterable[object]) -> bytes:
    """``records`` (mcap library record objects) as their bytes on disk."""
    b = RecordBuilder()
    for r in records:
        r.write(b)  # type: ignore[attr-defined]
    return b.end()


def _spill_dir_of(stream: IO[bytes]) -> str | None:
    """The folder of ``stream``'s file, if it is a named file (None: the system's temp)."""
    name = getattr(stream, "name", None)
    return os.path.dirname(os.path.abspath(name)) if isinstance(name, str) else None


def _compressor(name: str, zstd_level: int = ZSTD_LEVEL):
    if name == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=zstd_level).compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if name in ("", "none"):
        return None
    raise ValueError(f"unknown MCAP chunk compression {name!r}")


class LeanWriter:
    """Writes a chunked, indexed MCAP with a summary, like ``mcap.writer.Writer``."""

    def __init__(
        self,
        stream: IO[bytes],
        *,
        chunk_size: int,
        compression: str = "zstd",
        zstd_level: int = ZSTD_LEVEL,
    ) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compress = _compressor(compression, zstd_level)
        self._compression = "" if self._compress is None else compression
        self._pos = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes = ChunkIndexStore(_spill_dir_of(stream))
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._new_chunk()

    def _new_chunk(self) -> None:
        self._buf = bytearray()
        self._index: dict[int, array] = {}
        self._chunk_start: int | None = None
        self._chunk_end = 0

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def _record(self, rec: object) -> int:
        """Serialise one record with the mcap library; returns its offset."""
        offset = self._pos
        self._write(_serialised([rec]))
        return offset

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        s = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._schemas.append(s)
        self._record(s)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels) + 1
        c = Channel(
            id=cid, topic=topic, message_encoding=message_encoding, metadata={}, schema_id=schema_id
        )
        self._channels.append(c)
        self._counts[cid] = 0
        self._record(c)
        return cid

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        buf = self._buf
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = array("Q")
        idx.append(log_time)
        idx.append(len(buf))
        buf += _MESSAGE.pack(
            Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time
        )
        buf += data
        if self._chunk_start is None or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        self._counts[channel_id] += 1
        if len(buf) >= self._chunk_size:
            self.finalize_chunk()

    def add_messages(
        self,
        items: list[tuple[str, int, bytes]],
        channels: dict[str, int],
        channel_of: Callable[[str], int],
        sequences: dict[str, int],
    ) -> None:
        """``add_message`` for each ``(topic, log_time, data)`` (publish time = log time) in one
        loop: the channel id from ``channels`` (``channel_of`` registers a new topic), the
        sequence from ``sequences`` (topic -> messages so far, updated). Everything is packed
        into local lists first and added to the chunk only then, so a bad value
        (struct.error, TypeError) leaves the writer and ``sequences`` as they were."""
        pack = _MESSAGE.pack
        off = len(self._buf)
        pieces: list[bytes] = []
        local: dict[int, list[int]] = {}
        seen: dict[str, int] = {}
        for topic, t, data in items:
            cid = channels.get(topic) or channel_of(topic)
            seq = seen.get(topic)
            if seq is None:
                seq = sequences[topic]
            seen[topic] = seq + 1
            entries = local.get(cid)
            if entries is None:
                entries = local[cid] = []
            entries += (t, off)
            n = len(data)
            pieces += (pack(_OP_MESSAGE, _MESSAGE_FIXED + n, cid, seq & 0xFFFFFFFF, t, t), data)
            off += _MESSAGE_HEAD + n
        if not pieces:
            return
        sequences.update(seen)
        self._commit(pieces, local)

    def _commit(self, pieces: list[bytes], local: dict[int, list[int]]) -> None:
        """Packed messages into the open chunk: their bytes, index entries, counts, times."""
        index, counts = self._index, self._counts
        for cid, entries in local.items():
            idx = index.get(cid)
            if idx is None:
                idx = index[cid] = array("Q")
            idx.extend(entries)
            counts[cid] += len(entries) >> 1
            ts = entries[::2]
            lo, hi = min(ts), max(ts)
            if self._chunk_start is None or lo < self._chunk_start:
                self._chunk_start = lo
            if hi > self._chunk_end:
                self._chunk_end = hi
        self._buf += b"".join(pieces)
        if len(self._buf) >= self._chunk_size:
            self.finalize_chunk()

    def finalize_chunk(self) -> None:
        """Write the open chunk and its message indexes (nothing if it is empty)."""
        if self._chunk_start is None:
            return
        raw = bytes(self._buf)
        data = self._compress(raw) if self._compress else raw
        chunk = Chunk(
            compression=self._compression,
            data=data,
            message_start_time=self._chunk_start,
            message_end_time=self._chunk_end,
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        chunk_offset = self._record(chunk)
        chunk_length = self._pos - chunk_offset
        index_start = self._pos
        offsets: dict[int, int] = {}
        parts = []
        at = index_start
        for cid, entries in self._index.items():
            body = entries.tobytes() if array("Q").itemsize == 8 and _LITTLE else _le(entries)
            head = _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body))
            offsets[cid] = at
            parts.append(head)
            parts.append(body)
            at += len(head) + len(body)
        blob = b"".join(parts)
        self._write(blob)
        n = sum(len(e) // 2 for e in self._index.values())
        self._message_count += n
        if self._start_time is None or self._chunk_start < self._start_time:
            self._start_time = self._chunk_start
        self._end_time = max(self._end_time, self._chunk_end)
        self._chunk_indexes.add(
            ChunkIndex(
                chunk_length=chunk_length,
                chunk_start_offset=chunk_offset,
                compression=self._compression,
                compressed_size=len(data),
                message_end_time=self._chunk_end,
                message_index_length=len(blob),
                message_index_offsets=offsets,
                message_start_time=self._chunk_start,
                uncompressed_size=len(raw),
            )
        )
        self._new_chunk()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the kernel (no fsync)."""
        self.finalize_chunk()
        self._stream.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._pos - offset, name=name)
        )

    def finish(self) -> None:
        """Last chunk, data end, summary (schemas, channels, statistics, indexes), footer."""
        self.finalize_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        offsets: list[SummaryOffset] = []
        crc = 0

        def group(opcode: Opcode, blocks: Iterable[bytes]) -> None:
            nonlocal crc
            start = self._pos
            for block in blocks:
                crc = zlib.crc32(block, crc)
                self._write(block)
            if self._pos > start:
                offsets.append(SummaryOffset(opcode, start, self._pos - start))

        group(Opcode.SCHEMA, [_serialised(self._schemas)])
        group(Opcode.CHANNEL, [_serialised(self._channels)])
        group(Opcode.STATISTICS, [_serialised([self._statistics()])])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes.blocks())
        group(Opcode.METADATA_INDEX, [_serialised(self._metadata_indexes)])
        self._chunk_indexes.close()
        summary_offset_start = self._pos
        tail = _serialised(offsets)
        crc = zlib.crc32(tail, crc)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc
        )
        self._write(tail)
        self._record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._write(MAGIC)
        self._stream.flush()

    def _statistics(self) -> Statistics:
        return Statistics(
            attachment_count=0,
            channel_count=len(self._channels),
            channel_message_counts=dict(self._counts),
            chunk_count=self._chunk_indexes.count,
            message_count=self._message_count,
            message_end_time=self._end_time,
            message_start_time=self._start_time or 0,
            metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        )

    def tell(self) -> int:
        return self._pos


_LITTLE = struct.pack("=H", 1) == struct.pack("<H", 1)


def _le(entries: array) -> bytes:
    return struct.pack(f"<{len(entries)}Q", *entries)
