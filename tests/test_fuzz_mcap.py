"""Fuzzing the log readers: real ``hil sim --duration 0.05`` logs, truncated at random offsets,
with random bytes flipped and with zeroed pages, into hil/mcapio/reader.py and `hil log info`.

Two logs are made once per session with the real CLI: the default config (one zstd chunk)
and the same with ``flush_interval_s: 0.002`` and no compression (a dozen chunks, so a
cut or a flip costs some chunks, not all). The reference is what the ``mcap`` library's own
reader finds in the intact file. Properties: the readers never raise anything but a
ValueError naming the file; what they return is a sub-multiset of the reference; a cut
keeps every chunk that ends before it; whatever is missing is reported (unfinished, bad
chunks, skipped bytes, lost messages); `hil log recover` writes a file the ``mcap`` library
reads back whole. pytest-timeout bounds every test (a hang fails it).
"""

from __future__ import annotations

import io
import json
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from hil.config import DEFAULT_CONFIG
from hil.mcapio.info import log_info
from hil.mcapio.reader import LogReader, SalvageReport, recover
from tests.fuzz_settings import fuzz

#: (log time, publish time, payload): a message, whatever topic name a damaged file gives it
Key = tuple[int, int, bytes]


class Log:
    """A real log, its bytes, its messages and its chunks (a plain class: hypothesis prints
    the fixtures of a failing example, and this repr is short)."""

    def __init__(self, path: Path, data: bytes, reference: Counter[Key], chunks: list) -> None:
        self.path = path
        self.data = data
        self.reference = reference  # every message, by the mcap library's reader
        self.chunks: list[tuple[int, Counter[Key]]] = chunks  # (end offset, messages) each

    def __repr__(self) -> str:  # hypothesis prints the fixtures of a failing example
        return f"Log({self.path.name}, {len(self.data)} bytes, {len(self.chunks)} chunks)"


def _library_messages(path: Path) -> Counter[Key]:
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return Counter((m.log_time, m.publish_time, m.data) for _s, _c, m in reader.iter_messages())


def _chunks(data: bytes) -> list[tuple[int, Counter[Key]]]:
    """Each chunk record's end offset and messages, from a linear walk of an intact file."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[pos + 9 : pos + 9 + n])))
            inner = breakup_chunk(chunk, validate_crc=True)
            msgs = Counter(
                (m.log_time, m.publish_time, m.data) for m in inner if isinstance(m, Message)
            )
            out.append((pos + 9 + n, msgs))
        if op == 0x02:  # footer
            break
        pos += 9 + n
    return out


def _sim_log(tmp: Path, name: str, extra: str, duration_s: str = "0.05") -> Log:
    cfg = tmp / f"{name}.yaml"
    cfg.write_text(DEFAULT_CONFIG.read_text() + extra)
    logs = tmp / name
    r = subprocess.run(
        [sys.executable, "-m", "hil", "sim", str(cfg), "--duration", duration_s, "-q"]
        + ["--log-dir", str(logs)],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (path,) = logs.glob("*.mcap")
    data = path.read_bytes()
    reference = _library_messages(path)
    chunks = _chunks(data)
    assert sum((m for _e, m in chunks), Counter()) == reference and sum(reference.values()) > 200
    return Log(path, data, reference, chunks)


@pytest.fixture(scope="session")
def sim_logs(tmp_path_factory) -> dict[str, Log]:
    tmp = tmp_path_factory.mktemp("fuzz_mcap")
    small = "\nlogging:\n  flush_interval_s: 0.002\n  compression: none\n"
    # chunks close by wall time: 0.05 s of a fast lockstep loop can take less than the
    # writer's 5 ms wake-up, so the chunked log runs long enough for several
    chunked = _sim_log(tmp, "chunked", small, duration_s="0.3")
    logs = {"zstd": _sim_log(tmp, "zstd", ""), "chunked": chunked}
    assert len(logs["chunked"].chunks) >= 3
    return logs


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_mcap_work")


# --- damage ----------------------------------------------------------------------------------


@st.composite
def damage(draw, size: int) -> tuple[str, list]:
    """A cut at an offset, 1-8 bytes xor-ed with a random non-zero byte, or a zeroed page."""
    kind = draw(st.sampled_from(["cut", "flip", "flip", "zero"]))
    if kind == "cut":
        return kind, [draw(st.integers(0, size - 1))]
    if kind == "zero":
        start = draw(st.integers(0, size - 1))
        return kind, [(start, min(size, start + draw(st.sampled_from([1, 16, 512, 4096]))))]
    flips = st.tuples(st.integers(0, size - 1), st.integers(1, 255))
    return kind, draw(st.lists(flips, min_size=1, max_size=8))


def _apply(data: bytes, kind: str, args: list) -> bytes:
    if kind == "cut":
        return data[: args[0]]
    raw = bytearray(data)
    if kind == "zero":
        ((a, b),) = args
        raw[a:b] = bytes(b - a)
    else:
        for at, mask in args:
            raw[at] ^= mask
    return bytes(raw)


@st.composite
def damaged(draw, names=("zstd", "chunked", "chunked")) -> tuple[str, str, list]:
    name = draw(st.sampled_from(list(names)))
    size = {"zstd": 40_000, "chunked": 140_000}[name]  # about: offsets are taken mod size
    kind, args = draw(damage(size))
    return name, kind, args


def _materialise(log: Log, kind: str, args: list, out: Path) -> bytes:
    size = len(log.data)
    if kind == "cut":
        args = [args[0] % size]
    elif kind == "zero":
        ((a, b),) = args
        args = [(a % size, min(size, a % size + (b - a)))]
    else:
        args = [(at % size, m) for at, m in args]
    data = _apply(log.data, kind, args)
    out.write_bytes(data)
    return data


def _damage_reported(rep: SalvageReport) -> bool:
    return bool(
        not rep.complete
        or rep.chunks_bad
        or rep.bad_records
        or rep.skipped_bytes
        or rep.messages_lost
        or rep.torn_record
    )


def _read_all(path: Path) -> tuple[Counter[Key], LogReader]:
    reader = LogReader(path)
    got = Counter((m.log_time_ns, m.publish_time_ns, m.data) for m in reader.messages())
    reader.channels()
    reader.metadata()
    decoded = reader.by_topic()  # every payload through the JSON decoder
    assert sum(map(len, decoded.values())) == sum(got.values())
    return got, reader


def _refusal_is_clear(exc: ValueError, path: Path) -> None:
    text = str(exc)
    assert str(path) in text and "\n" not in text and len(text) < 500, text


# --- properties ------------------------------------------------------------------------------


def test_the_intact_logs_read_whole(sim_logs) -> None:
    for log in sim_logs.values():
        got, reader = _read_all(log.path)
        assert got == log.reference
        assert not _damage_reported(reader.report)


@fuzz(250)
@given(damaged())
def test_damaged_logs_read_a_subset_and_report_what_is_missing(sim_logs, work, case) -> None:
    name, kind, args = case
    log = sim_logs[name]
    path = work / "damaged.mcap"
    data = _materialise(log, kind, args, path)
    try:
        got, reader = _read_all(path)
    except ValueError as exc:  # the only refusal: not an MCAP file (the magic is damaged)
        _refusal_is_clear(exc, path)
        assert data[:8] != log.data[:8], exc
        return
    assert not got - log.reference, "messages that are not in the intact file"
    rep = reader.report
    if got != log.reference:
        assert _damage_reported(rep), ("silent loss", kind, args, rep)
    if kind == "cut":
        assert not rep.complete
        cut = len(data)
        for end, msgs in log.chunks:
            if end <= cut:  # a chunk wholly before the cut is never lost
                assert not msgs - got, (cut, end)
    if kind == "cut" or got != log.reference:
        info = log_info(path)
        assert info.recovery_note or not info.complete or info.chunks_bad, info


@fuzz(40)
@given(damaged(names=("chunked",)))
def test_recover_writes_a_valid_mcap_of_what_was_intact(sim_logs, work, case) -> None:
    _name, kind, args = case
    log = sim_logs["chunked"]
    path = work / "to_recover.mcap"
    _materialise(log, kind, args, path)
    out = work / "recovered.mcap"
    out.unlink(missing_ok=True)
    try:
        rep = recover(path, out)
    except ValueError as exc:
        _refusal_is_clear(exc, path)
        assert not out.exists()  # a failed recover leaves nothing behind
        return
    finally:
        assert not list(work.glob(".recovered.mcap.*")), "a temporary file left behind"
    recovered = _library_messages(out)  # the mcap library reads the whole output
    assert not recovered - log.reference
    assert sum(recovered.values()) == sum(rep.messages.values())
    got, _ = _read_all(path)
    assert recovered == got


# --- the real CLI ----------------------------------------------------------------------------


def _log_info_cli(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", "log", "info", "--json", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )


@fuzz(4)
@given(damaged())
def test_hil_log_info_exits_0_or_2_never_a_traceback(sim_logs, work, case) -> None:
    name, kind, args = case
    log = sim_logs[name]
    path = work / "cli.mcap"
    _materialise(log, kind, args, path)
    r = _log_info_cli(path)
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.returncode in (0, 2), (r.returncode, r.stderr[-2000:])
    if r.returncode == 2:
        assert len(r.stderr.splitlines()) == 1 and str(path) in r.stderr, r.stderr
        return
    info = json.loads(r.stdout)
    got = sum(c["count"] for c in info["channels"])
    assert got <= sum(log.reference.values())
    if kind == "cut":
        assert info["complete"] is False and info["recovery_note"], info


@pytest.mark.parametrize("cut", [3, 9, 100])
def test_hil_log_info_on_a_file_cut_near_its_start(sim_logs, work, cut: int) -> None:
    path = work / f"cut{cut}.mcap"
    path.write_bytes(sim_logs["zstd"].data[:cut])
    r = _log_info_cli(path)
    assert "Traceback" not in r.stderr and r.returncode in (0, 2), r.stderr[-2000:]


# --- the defects this fuzzing found, pinned --------------------------------------------------


def test_a_flipped_header_length_is_skipped_not_a_memory_error(sim_logs, work) -> None:
    """Found by the fuzzer: byte 13 is inside the header's length field; the indexed read
    took that length from the file and read (or allocated) up to 2^64 bytes."""
    log = sim_logs["zstd"]
    path = work / "header.mcap"
    path.write_bytes(_apply(log.data, "flip", [(13, 6)]))
    got, reader = _read_all(path)
    assert got == log.reference
    assert reader.report.bad_records == 1 and "header" in reader.report.notes[0]


def test_a_damaged_schema_in_the_summary_is_caught_by_the_summary_crc(sim_logs, work) -> None:
    """Found by the fuzzer: a flip in the summary's copy of a JSON schema (no CRC of its own)
    made `channels()` raise JSONDecodeError; the footer's summary CRC covers it."""
    log = sim_logs["chunked"]
    summary_start = struct.unpack_from("<Q", log.data, len(log.data) - 8 - 20 - 9 + 9)[0]
    at = log.data.index(b'"properties"', summary_start)
    path = work / "summary.mcap"
    path.write_bytes(_apply(log.data, "flip", [(at, 1)]))  # '"' -> '#': not JSON any more
    got, reader = _read_all(path)
    assert got == log.reference
    assert reader.report.complete and not reader.report.indexed
    assert any("summary" in n for n in reader.report.notes)
    assert all(schema for _name, schema in reader.channels().values())  # the data section's


def test_messages_of_a_damaged_channel_record_are_counted_not_dropped_silently(
    sim_logs, work
) -> None:
    """Found by the long profile: a flip in a channel record's id (records outside chunks
    have no CRC) plus one in the summary (so the file is walked) lost that channel's
    messages with nothing reported."""
    log = sim_logs["chunked"]
    pos = 8
    while True:  # the first channel record of the data section
        op, n = struct.unpack_from("<BQ", log.data, pos)
        if op == 0x04:
            break
        pos += 9 + n
    crc_at = len(log.data) - 8 - 4  # the footer's summary CRC
    path = work / "channel.mcap"
    path.write_bytes(_apply(log.data, "flip", [(pos + 9, 0x40), (crc_at, 1)]))
    got, reader = _read_all(path)
    rep = reader.report
    assert got != log.reference and not got - log.reference
    assert rep.orphan_messages == sum((log.reference - got).values()) > 0
    assert rep.bad_records >= rep.orphan_messages and "no known channel" in rep.summary()
    assert log_info(path).recovery_note


def test_a_record_misread_as_a_footer_resyncs_and_reports(sim_logs, work) -> None:
    """Found by the long profile: a schema record's opcode flipped to FOOTER (0x03 -> 0x02)
    ended the walk there, and `hil log info` called the file finished with nothing lost."""
    log = sim_logs["zstd"]
    pos = 8
    while True:  # the first schema record of the data section
        op, n = struct.unpack_from("<BQ", log.data, pos)
        if op == 0x03:
            break
        pos += 9 + n
    crc_at = len(log.data) - 8 - 4  # and the summary CRC, so that the file is walked
    path = work / "footer.mcap"
    path.write_bytes(_apply(log.data, "flip", [(pos, 1), (crc_at, 1)]))
    got, reader = _read_all(path)
    assert not got - log.reference and _damage_reported(reader.report)
    assert reader.report.skipped_bytes > 0 and reader.report.complete
    info = log_info(path)
    assert info.recovery_note and "FOOTER" in info.recovery_note
