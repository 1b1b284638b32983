"""The writer's memory stays flat however many chunks a log has (the soak's +6.4 MB/hour).

``LeanWriter`` keeps every chunk's Chunk Index record for the summary. Kept as ``ChunkIndex``
objects they cost about 800 bytes a chunk (measured before the change: 800.5); serialised into
a spooled scratch file they cost nothing once the spool has moved to disk. The file must still
be one the ``mcap`` library reads through its summary, with a summary CRC that checks.
"""

from __future__ import annotations

import gc
import struct
import tracemalloc
import zlib
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.mcapio import mcapwriter
from hil.mcapio.mcapwriter import LeanWriter
from tests import mcap_js_reader

CHANNELS = 6


def _writer(path: Path) -> tuple[LeanWriter, list[int]]:
    w = LeanWriter(path.open("wb"), chunk_size=1 << 20)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    return w, [w.register_channel(f"/t{i}", "json", sid) for i in range(CHANNELS)]


def _one_chunk(w: LeanWriter, cids: list[int], k: int) -> None:
    for c in cids:
        w.add_message(c, k * 1000 + c, b'{"k":%d}' % k, k * 1000 + c, k)
    w.finalize_chunk()


def test_memory_per_chunk_is_flat_once_the_spool_is_on_disk(tmp_path: Path) -> None:
    w, cids = _writer(tmp_path / "a.mcap")
    warm = mcapwriter.CHUNK_INDEX_SPOOL_BYTES // 100  # past the in-memory spool
    for k in range(warm):
        _one_chunk(w, cids, k)
    n = 5000
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(warm, warm + n):
            _one_chunk(w, cids, k)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    w.finish()
    # a serialised Chunk Index of 6 channels is 9 + 7*8 + 4 + 6*10 + 4 + 4 = 137 bytes: a
    # store that kept them in memory would grow by at least that much a chunk
    assert grown / n < 16, f"{grown / n:.1f} bytes a chunk"


@pytest.mark.parametrize("spool_bytes", [1 << 30, 4096], ids=["in memory", "spilled"])
def test_the_summary_indexes_every_chunk_and_its_crc_checks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, spool_bytes: int
) -> None:
    monkeypatch.setattr(mcapwriter, "CHUNK_INDEX_SPOOL_BYTES", spool_bytes)
    path = tmp_path / "b.mcap"
    w, cids = _writer(path)
    chunks = 300  # 300 * 137 bytes: past a 4 kB spool
    for k in range(chunks):
        _one_chunk(w, cids, k)
    w.add_metadata("m", {"a": "b"})
    w.finish()
    data = path.read_bytes()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert len(summary.chunk_indexes) == chunks == summary.statistics.chunk_count
        assert [ci.message_start_time for ci in summary.chunk_indexes] == [
            k * 1000 + 1 for k in range(chunks)
        ]
        got = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages()]
    want = [(f"/t{c - 1}", k * 1000 + c, b'{"k":%d}' % k) for k in range(chunks) for c in cids]
    assert got == want
    # the footer's summary CRC, recomputed here from the bytes (the mcap spec: the summary
    # section, then the footer's opcode, length, summary start and summary offset start)
    footer = data[-8 - 29 : -8]
    opcode, length, summary_start, offset_start, crc = struct.unpack("<BQQQI", footer)
    assert (opcode, length) == (0x02, 20)
    assert zlib.crc32(data[summary_start : len(data) - 8 - 4]) == crc
    assert offset_start > summary_start


def test_a_spilled_index_opens_in_foxglove_s_mcap_reader(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """@mcap/core (tests/mcap_js_reader.py) checks the summary CRC and reads through the
    chunk indexes: a file whose index went through the scratch file opens whole."""
    monkeypatch.setattr(mcapwriter, "CHUNK_INDEX_SPOOL_BYTES", 4096)
    path = tmp_path / "c.mcap"
    w, cids = _writer(path)
    for k in range(300):
        _one_chunk(w, cids, k)
    w.finish()
    try:
        (got,) = mcap_js_reader.read([path])
    except mcap_js_reader.ReaderUnavailable as exc:
        pytest.skip(str(exc))
    want = {f"/t{i}": 300 for i in range(CHANNELS)}
    assert got["indexed"] == {
        "topics": want,
        "chunks": 300,
        "statistics_messages": 300 * CHANNELS,
        "statistics_chunks": 300,
    }
    assert got["stream"] == {"topics": want, "done": True}
