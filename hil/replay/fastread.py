"""The few topics a replay needs, read fast from a finished log.

:meth:`hil.mcapio.reader.LogReader.messages` parses every record of every chunk with the
``mcap`` library's Python reader (~20 us a message; a 1 kHz log has five messages a cycle),
which alone held ``--check`` to ~8x real time. Here a finished file's chunk index (its
summary, CRC checked by :func:`hil.mcapio.reader._summary`) is used to open only the chunks
that hold a wanted channel, each decompressed once, its CRC checked, and walked with
``struct`` at the offsets of the chunk's message index, slicing out only the wanted
channels' messages. A chunk that fails its CRC or decompression is skipped, as
``LogReader.messages`` skips it; an unfinished file, or one without an intact summary, is
read by ``LogReader.messages`` itself (recovery). Same messages, same order
(tests/test_replay_fastread.py compares the two).

:func:`decode` parses a record with orjson (the stdlib's json.loads was the other half of
the cost).
"""

from __future__ import annotations

import json
import struct
import sys
import zlib
from array import array
from collections.abc import Iterable, Iterator
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Chunk

from hil.mcapio import schemas
from hil.mcapio.reader import LogReader, PartsReader, _read_at, _stream, _summary

_OPHEAD = struct.Struct("<BQ")
_CHANNEL = struct.Struct("<H")
_LOG_TIME = struct.Struct("<Q")
_MESSAGE_HEAD = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
_MESSAGE = int(Opcode.MESSAGE)
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, bytes of (time, offset) pairs


class _Unreadable(Exception):
    """This file is not for the fast path (then LogReader.messages reads it)."""


def messages(
    reader: LogReader, topics: Iterable[str], notes: list[str] | None = None
) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log_time_ns, data)`` of ``topics``, in file order, as ``reader.messages``
    gives them; a damaged chunk is skipped (as there) and said in ``notes``."""
    wanted = set(topics)
    parts = reader.parts if isinstance(reader, PartsReader) else [reader]
    for part in parts:
        try:
            plan = _plan(part.path, wanted) if part.complete else None
        except _Unreadable:
            plan = None
        if plan is None:
            for m in part.messages(wanted):
                yield m.topic, m.log_time_ns, m.data
        else:
            yield from _chunks(part, *plan, notes)


def _plan(path: Path, wanted: set[str]):
    """The chunk indexes holding a wanted channel, and channel id -> topic; None: no summary."""
    with open(path, "rb") as f:
        summary = _summary(f)
    if summary is None:
        return None
    ids = {c.id: c.topic for c in summary.channels.values() if c.topic in wanted}
    chunks = sorted(
        (ci for ci in summary.chunk_indexes if ids.keys() & ci.message_index_offsets.keys()),
        key=lambda ci: ci.chunk_start_offset,
    )
    return chunks, ids


def _chunks(
    part: LogReader, chunks, ids: dict[int, str], notes: list[str] | None
) -> Iterator[tuple[str, int, bytes]]:
    with open(part.path, "rb") as f:
        for ci in chunks:
            try:
                buf = _chunk_records(f, ci)
            except Exception as exc:  # skipped, as the recovering reader skips it
                if notes is not None:
                    notes.append(
                        f"{part.path}: chunk at byte {ci.chunk_start_offset} skipped "
                        f"({type(exc).__name__}: {exc})"
                    )
                continue
            offsets = _indexed_offsets(f, ci, ids)
            try:
                found = None if offsets is None else _at(buf, offsets, ids)
            except _Unreadable:
                found = None
            yield from (_walk(buf, ids) if found is None else found)


def _chunk_records(f, ci) -> bytes:
    """A chunk's records, decompressed, CRC checked."""
    opcode, body = _read_at(f, ci.chunk_start_offset, ci.chunk_length)
    if opcode != Opcode.CHUNK:
        raise _Unreadable("not a chunk where the index says one is")
    chunk = Chunk.read(_stream(body))
    if chunk.compression == "zstd":
        import zstandard

        buf = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    elif chunk.compression == "lz4":
        import lz4.frame

        buf = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        buf = chunk.data
    else:
        raise _Unreadable(f"compression {chunk.compression!r}")
    if len(buf) != chunk.uncompressed_size or (
        chunk.uncompressed_crc and zlib.crc32(buf) != chunk.uncompressed_crc
    ):
        raise _Unreadable("chunk CRC or size")
    return buf


def _walk(buf: bytes, ids: dict[int, str]) -> Iterator[tuple[str, int, bytes]]:
    """The wanted channels' messages of one chunk's records (``struct`` over the bytes)."""
    unpack_head, unpack_cid, unpack_t = (
        _OPHEAD.unpack_from,
        _CHANNEL.unpack_from,
        _LOG_TIME.unpack_from,
    )
    pos, end = 0, len(buf)
    while pos + 9 <= end:
        opcode, length = unpack_head(buf, pos)
        body = pos + 9
        pos = body + length
        if opcode == _MESSAGE and pos <= end:
            topic = ids.get(unpack_cid(buf, body)[0])
            if topic is not None:
                yield topic, unpack_t(buf, body + 6)[0], buf[body + _MESSAGE_HEAD : pos]


def _indexed_offsets(f, ci, ids: dict[int, str]) -> list[int] | None:
    """Where the wanted channels' messages start in the chunk's records, in file order,
    from the chunk's message index records (None: no usable index; then walk)."""
    out: list[int] = []
    for cid in ids.keys() & ci.message_index_offsets.keys():
        f.seek(ci.message_index_offsets[cid])
        head = f.read(_INDEX_HEAD.size)
        if len(head) != _INDEX_HEAD.size:
            return None
        opcode, _, index_cid, n = _INDEX_HEAD.unpack(head)
        if opcode != Opcode.MESSAGE_INDEX or index_cid != cid or n % 16:
            return None
        pairs = array("Q")
        pairs.frombytes(f.read(n))
        if sys.byteorder != "little":
            pairs.byteswap()
        out.extend(pairs[1::2])  # (log_time, offset) pairs
    out.sort()
    return out


def _at(buf: bytes, offsets: list[int], ids: dict[int, str]) -> list[tuple[str, int, bytes]]:
    """The messages at ``offsets`` of one chunk's records (each checked to be one, all
    before any is returned)."""
    unpack_head, unpack_cid, unpack_t = (
        _OPHEAD.unpack_from,
        _CHANNEL.unpack_from,
        _LOG_TIME.unpack_from,
    )
    end = len(buf)
    out = []
    for pos in offsets:
        if pos + 9 + _MESSAGE_HEAD > end:
            raise _Unreadable(f"offset {pos} beyond a chunk")
        opcode, length = unpack_head(buf, pos)
        body = pos + 9
        topic = ids.get(unpack_cid(buf, body)[0])
        if opcode != _MESSAGE or topic is None or body + length > end:
            raise _Unreadable(f"no wanted message at offset {pos} of a chunk")
        out.append((topic, unpack_t(buf, body + 6)[0], buf[body + _MESSAGE_HEAD : body + length]))
    return out


try:  # a dependency (pyproject.toml); ~6x json.loads on a cycle record
    from orjson import loads as _loads
except ImportError:
    _loads = json.loads


def decode(data: bytes) -> dict:
    """A record as :func:`hil.mcapio.schemas.decode` gives it (NaN/inf put back), parsed by
    orjson: its floats are the correctly rounded doubles json.loads gives
    (tests/test_replay_check.py compares every float of a log), at a sixth of the cost."""
    rec = _loads(data)
    if "nonfinite" in rec:
        schemas.restore_nonfinite(rec)
    return rec
