"""hil/report/fastread.py gives exactly LogReader's messages (all topics or some, a chunk
damaged or not, a killed file) and the same decoded records."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.mcapio.reader import LogReader
from hil.report.fastread import FastLogReader, decode

ROOT = Path(__file__).resolve().parents[1]
TOPIC_SETS = [None, ["/hil/cycle"], ["/hil/cycle", "/plant/state", "/hil/events"], ["/nope"]]


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("fast")
    r = subprocess.run(
        [sys.executable, "-m", "hil", "sim", str(ROOT / "configs" / "ma_hori_stable.yaml"),
         "--duration", "0.5", "--log-dir", str(tmp), "--json"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    return Path(json.loads(r.stdout)["log"])


def _same(path: Path) -> None:
    for topics in TOPIC_SETS:
        want = list(LogReader(path).messages(topics))
        got = list(FastLogReader(path).messages(topics))
        assert got == want, topics


def test_same_messages_and_records(log: Path) -> None:
    _same(log)
    for m in LogReader(log).messages():
        assert decode(m.data) == m.record()


CRC_AT = 1 + 8 + 8 + 8 + 8  # opcode, length, start and end time, uncompressed size


@pytest.mark.parametrize("where", ["records", "crc"])
def test_a_damaged_chunk_is_skipped_as_logreader_skips_it(log: Path, tmp_path: Path, where) -> None:
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    ci = sorted(chunks, key=lambda c: c.chunk_start_offset)[1]
    data = bytearray(log.read_bytes())
    if where == "records":  # inside its compressed records
        data[ci.chunk_start_offset + ci.chunk_length - 10] ^= 0xFF
    else:  # the records decompress, their CRC does not match
        data[ci.chunk_start_offset + CRC_AT] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    _same(bad)
    fast = FastLogReader(bad)
    assert sum(1 for _ in fast.messages()) < sum(1 for _ in LogReader(log).messages())
    assert fast.bad_chunks == 1


def test_a_killed_file_reads_through_logreader(log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    _same(cut)
    assert sum(1 for _ in FastLogReader(cut).messages(["/hil/cycle"])) > 0
