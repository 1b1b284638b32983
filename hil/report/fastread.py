"""A faster message loop for finished logs: the report reads a 10-minute 1 kHz log (3 million
messages) inside its time budget.

:class:`FastLogReader` is a :class:`~hil.mcapio.reader.LogReader` whose ``messages`` walks a
finished file's chunks through its (CRC-checked) summary index with one ``struct`` call per
record, building a message object only for the topics asked for; the mcap library's
per-record objects cost ~20 us a message. Every chunk's CRC is checked; a chunk that fails
(CRC, decompression, framing) is skipped and counted in ``bad_chunks``, as the recovery
path does. A file without an intact summary (killed, damaged) is read by LogReader itself.
:func:`decode` is the record decode with orjson (a project dependency), NaN/inf put back by
the one helper that does it (hil.mcapio.schemas.restore_nonfinite).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import orjson

from hil.mcapio import schemas
from hil.mcapio.reader import LoggedMessage, LogReader, PartsReader, _summary
from hil.replay.window import open_run

_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, entries' byte length
_U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def decode(data: bytes) -> dict:
    """JSON bytes -> record, NaN/inf restored (what LoggedMessage.record() returns)."""
    rec = orjson.loads(data)
    return schemas.restore_nonfinite(rec) if "nonfinite" in rec else rec


def _decompress(compression: str, raw: bytes | memoryview, size: int) -> bytes:
    if compression == "":
        return bytes(raw)
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(raw)
    raise ValueError(f"unknown chunk compression {compression!r}")


class FastLogReader(LogReader):
    """LogReader with a fast ``messages`` for finished files (same messages, same order)."""

    def __init__(self, path: str | Path) -> None:
        super().__init__(path)
        self.bad_chunks = 0

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LoggedMessage]:
        if not self.complete:
            yield from super().messages(topics)
            return
        with open(self.path, "rb") as f:
            summary = _summary(f)
            if summary is None:
                yield from super().messages(topics)
                return
            wanted = set(topics) if topics is not None else None
            chans = {
                cid: (
                    ch.topic,
                    summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "",
                )
                for cid, ch in summary.channels.items()
                if wanted is None or ch.topic in wanted
            }
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                offsets = _indexed_offsets(f, ci, chans) if wanted is not None else None
                if offsets is not None and offsets.size == 0:
                    continue  # none of the topics asked for in this chunk
                records = self._chunk(f, ci)
                if records is None:
                    continue
                if offsets is None:
                    yield from _walk(records, chans)
                else:
                    yield from _at(records, offsets, chans)

    def _chunk(self, f, ci) -> bytes | None:
        """A chunk's records, decompressed and CRC-checked; None (counted) when bad."""
        try:
            f.seek(ci.chunk_start_offset)
            raw = memoryview(f.read(ci.chunk_length))
            op, _n, _t0, _t1, size, crc = _CHUNK_HEAD.unpack_from(raw)
            if op != _OP_CHUNK:
                raise ValueError("not a chunk")
            pos = _CHUNK_HEAD.size
            (clen,) = struct.unpack_from("<I", raw, pos)
            compression = bytes(raw[pos + 4 : pos + 4 + clen]).decode()
            pos += 4 + clen
            (rlen,) = _U64.unpack_from(raw, pos)
            records = _decompress(compression, raw[pos + 8 : pos + 8 + rlen], size)
            if len(records) != size or (crc and zlib.crc32(records) != crc):
                raise ValueError("chunk CRC or size mismatch")
        except Exception:
            self.bad_chunks += 1
            return None
        return records


def _walk(buf: bytes, chans: dict[int, tuple[str, str]]) -> Iterator[LoggedMessage]:
    pos, end = 0, len(buf)
    unpack_len, unpack_head = _U64.unpack_from, _MESSAGE_HEAD.unpack_from
    while pos + 9 <= end:
        op = buf[pos]
        (n,) = unpack_len(buf, pos + 1)
        body = pos + 9
        pos = body + n
        if op != _OP_MESSAGE or pos > end:
            continue
        cid, seqno, log_t, pub_t = unpack_head(buf, body)
        ch = chans.get(cid)
        if ch is not None:
            yield LoggedMessage(ch[0], log_t, pub_t, seqno, buf[body + 22 : pos], ch[1])


def _indexed_offsets(f, ci, chans: dict[int, tuple[str, str]]) -> np.ndarray | None:
    """Where in the chunk's records the messages of ``chans`` are, in file order, from the
    chunk's message index records; None when there are none to trust (then: walk)."""
    mine = {cid: off for cid, off in ci.message_index_offsets.items() if cid in chans}
    if not ci.message_index_offsets or ci.message_index_length <= 0:
        return None
    parts = []
    try:
        for cid, off in mine.items():
            f.seek(off)
            head = f.read(_INDEX_HEAD.size)
            op, _n, chan, nbytes = _INDEX_HEAD.unpack(head)
            if op != _OP_MESSAGE_INDEX or chan != cid or nbytes % 16:
                return None
            entries = np.frombuffer(f.read(nbytes), dtype="<u8").reshape(-1, 2)
            parts.append(entries[:, 1])
    except (struct.error, ValueError, OSError):
        return None
    if not parts:
        return np.empty(0, dtype=np.uint64)
    return np.sort(np.concatenate(parts), kind="stable")


def _at(
    buf: bytes, offsets: np.ndarray, chans: dict[int, tuple[str, str]]
) -> Iterator[LoggedMessage]:
    """The messages at ``offsets`` (record starts) of a chunk's records."""
    end = len(buf)
    unpack_len, unpack_head = _U64.unpack_from, _MESSAGE_HEAD.unpack_from
    for pos in offsets.tolist():
        if pos + 9 + _MESSAGE_HEAD.size > end or buf[pos] != _OP_MESSAGE:
            continue
        (n,) = unpack_len(buf, pos + 1)
        body = pos + 9
        cid, seqno, log_t, pub_t = unpack_head(buf, body)
        ch = chans.get(cid)
        if ch is not None and body + n <= end:
            yield LoggedMessage(ch[0], log_t, pub_t, seqno, buf[body + 22 : body + n], ch[1])


def open_run_fast(path: str | Path) -> LogReader:
    """:func:`hil.replay.window.open_run` with each file read by :class:`FastLogReader`."""
    reader = open_run(path)
    if isinstance(reader, PartsReader):
        reader.parts = [FastLogReader(p) for p in reader.paths]
        return reader
    return FastLogReader(reader.path)
