"""The log under hostile conditions: a foreign ``hil`` package in the working directory,
recover onto a hard link of its input, corrupted chunks and records, the writer killed or out
of disk space mid-run (the run must not report success), a bad /can record under can.player.

Process defects are tested with real processes: the `hil sim` CLI started from a tmp cwd,
the real writer process found as its child and killed with os.kill.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil import mcapio
from hil.cli import main
from hil.config import LoggingConfig
from hil.mcapio.can_plugin import frame_record
from hil.mcapio.filewriter import McapFile
from hil.mcapio.reader import salvage
from tests.child_signals import default_stop_signals

HIL = [sys.executable, "-m", "hil"]


def cycle(seq: int) -> dict:
    return {"seq": seq, "speed_rad_s": seq * 0.1, "setpoint_rad_s": 50.0, "command_raw": 1.0}


def _hil(capsys: pytest.CaptureFixture, *args: str) -> subprocess.CompletedProcess:
    """The real `hil` CLI entry point, in this process."""
    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


def _chunked_log(path: Path, compression: str = "zstd", *, finish: bool = True) -> Path:
    """400 cycles in 10 chunks of 40 (one flush per 40 records)."""
    with open(path, "xb") as f:
        mf = McapFile(f, compression=compression, metadata={"hil": {"x": "y"}})
        for i in range(400):
            mf.write("/hil/cycle", cycle(i), 1_000_000 * (i + 1))
            if i % 40 == 39:
                mf.flush()
        if finish:
            mf.finish()
    return path


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(offset, length) of every chunk record, from a linear walk of the file."""
    data = path.read_bytes()
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            out.append((pos, 9 + n))
        if op == 0x02:  # footer
            break
        pos += 9 + n
    return out


# --- 1: the writer process runs this project's code, not the working directory's -------


def test_a_hil_package_in_the_working_directory_is_not_run_by_the_writer(tmp_path: Path) -> None:
    (tmp_path / "hil" / "mcapio").mkdir(parents=True)
    (tmp_path / "hil" / "__init__.py").write_text('print("FOREIGN CODE RAN", flush=True)\n')
    (tmp_path / "hil" / "mcapio" / "__init__.py").write_text("")
    # -P: the parent starts like the `hil` console script (no cwd on its path); the writer
    # process it starts must not put the cwd first either
    r = subprocess.run(
        [sys.executable, "-P", "-m", "hil", "sim", "--duration", "0.2", "-q", "--log-dir", "logs"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "FOREIGN CODE RAN" not in r.stdout + r.stderr
    assert r.returncode == 0, r.stderr[-2000:]
    (log,) = (tmp_path / "logs").glob("*.mcap")
    assert mcapio.is_complete(log)


# --- 2: recover never destroys its input, and a failed recover leaves nothing ------------


def test_recover_onto_a_hard_link_of_its_input_refuses_and_keeps_the_input(
    tmp_path: Path, capsys
) -> None:
    k = _chunked_log(tmp_path / "k.mcap")
    (tmp_path / "cut.mcap").write_bytes(k.read_bytes()[:-200])  # a killed run's file
    k.unlink()
    k = tmp_path / "cut.mcap"
    before = k.read_bytes()
    os.link(k, tmp_path / "h.mcap")
    r = _hil(capsys, "log", "recover", str(k), "-o", str(tmp_path / "h.mcap"), "--force")
    assert r.returncode == 2 and "same file" in r.stderr
    assert k.read_bytes() == before
    os.symlink(k, tmp_path / "s.mcap")
    r = _hil(capsys, "log", "recover", str(k), "-o", str(tmp_path / "s.mcap"), "--force")
    assert r.returncode == 2 and k.read_bytes() == before
    with pytest.raises(ValueError, match="same file"):
        mcapio.recover(k, tmp_path / "h.mcap", overwrite=True)
    assert k.read_bytes() == before


def test_a_failed_recover_leaves_no_output_and_keeps_an_old_one(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an MCAP file at all")
    out = tmp_path / "out.mcap"
    r = _hil(capsys, "log", "recover", str(bad), "-o", str(out))
    assert r.returncode == 2 and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]  # no temporary left
    out.write_bytes(b"an older output")
    r = _hil(capsys, "log", "recover", str(bad), "-o", str(out), "--force")
    assert r.returncode == 2 and out.read_bytes() == b"an older output"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "out.mcap"]
    good = _chunked_log(tmp_path / "good.mcap")
    assert _hil(capsys, "log", "recover", str(good), "-o", str(out)).returncode == 2  # exists
    assert _hil(capsys, "log", "recover", str(good), "-o", str(out), "--force").returncode == 0
    assert len(mcapio.read_records(out, "/hil/cycle")) == 400


# --- 3: readers skip a bad chunk or record and say what was lost -------------------------


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_one_corrupted_chunk_in_a_finished_log_is_skipped_and_reported(
    tmp_path: Path, capsys, compression: str
) -> None:
    path = _chunked_log(tmp_path / "c.mcap", compression)
    off, n = _chunk_offsets(path)[3]  # the fourth chunk: seq 120..159
    data = bytearray(path.read_bytes())
    mid = off + n // 2
    data[mid : mid + 16] = bytes(b ^ 0xA5 for b in data[mid : mid + 16])
    path.write_bytes(bytes(data))
    assert mcapio.is_complete(path)
    seqs = [r["seq"] for r in mcapio.read_records(path, "/hil/cycle")]
    assert seqs == [*range(120), *range(160, 400)]
    r = _hil(capsys, "log", "info", str(path))
    assert r.returncode == 0, r.stderr
    assert "1 chunk" in r.stdout and "40 messages" in r.stdout and "/hil/cycle" in r.stdout
    info = json.loads(_hil(capsys, "log", "info", "--json", str(path)).stdout)
    assert info["complete"] and info["chunks_bad"] == 1
    assert info["messages_lost"] == {"/hil/cycle": 40}
    out = tmp_path / "r.mcap"
    rep = json.loads(_hil(capsys, "log", "recover", str(path), "-o", str(out), "--json").stdout)
    assert rep["complete"] and rep["chunks_bad"] == 1 and rep["messages_lost"] == {"/hil/cycle": 40}
    assert len(mcapio.read_records(out, "/hil/cycle")) == 360


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_one_corrupted_chunk_in_an_unfinished_log_is_skipped_and_the_walk_goes_on(
    tmp_path: Path, compression: str
) -> None:
    """No summary to index (a killed run): the record walk meets the damaged chunk, its CRC
    or decompression fails, and the six chunks after it are still read (issue 13: readers
    stopped at the first bad chunk)."""
    path = _chunked_log(tmp_path / "w.mcap", compression, finish=False)
    off, n = _chunk_offsets(path)[3]  # the fourth of 10 chunks of 40: seq 120..159
    data = bytearray(path.read_bytes())
    mid = off + n // 2
    data[mid : mid + 16] = bytes(b ^ 0xA5 for b in data[mid : mid + 16])
    path.write_bytes(bytes(data))
    assert not mcapio.is_complete(path)
    report = mcapio.SalvageReport(str(path))
    n = sum(1 for m in salvage(path, report) if type(m).__name__ == "Message")
    assert n == 360 and report.chunks_bad == 1 and report.chunks_ok == 9
    assert not report.indexed
    assert [r["seq"] for r in mcapio.read_records(path, "/hil/cycle")] == [
        *range(120),
        *range(160, 400),
    ]


def test_a_bad_chunk_length_in_a_finished_log_uses_the_chunk_index(tmp_path: Path) -> None:
    path = _chunked_log(tmp_path / "l.mcap")
    off, _ = _chunk_offsets(path)[2]
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, off + 1, 1 << 40)  # the chunk's length field: nonsense
    path.write_bytes(bytes(data))
    report = mcapio.SalvageReport(str(path))
    msgs = [m for m in salvage(path, report) if type(m).__name__ == "Message"]
    assert len(msgs) == 360
    assert report.complete and report.chunks_bad == 1 and report.chunks_ok == 9
    assert report.messages_lost == {"/hil/cycle": 40}
    assert "finished" in report.summary() and "unfinished" not in report.summary()


@pytest.mark.parametrize("length", [1 << 62, 1 << 20], ids=["beyond any memory", "beyond the file"])
def test_a_skipped_chunk_s_damaged_message_index_is_not_read_as_a_size(
    tmp_path: Path, length: int
) -> None:
    """The long fuzz profile's find: a skipped chunk's lost messages are counted from its
    message index, whose record length, damaged, was read as a size (MemoryError)."""
    path = _chunked_log(tmp_path / "m.mcap")
    off, n = _chunk_offsets(path)[3]
    data = bytearray(path.read_bytes())
    data[off + n // 2 : off + n // 2 + 16] = bytes(16)  # the chunk: skipped, CRC
    index_at = off + 9 + struct.unpack_from("<Q", data, off + 1)[0]  # its message index
    assert data[index_at] == 0x07  # Message Index opcode
    struct.pack_into("<Q", data, index_at + 1, length)
    path.write_bytes(bytes(data))
    report = mcapio.SalvageReport(str(path))
    msgs = [m for m in salvage(path, report) if type(m).__name__ == "Message"]
    assert len(msgs) == 360
    assert report.complete and report.chunks_bad == 1 and report.chunks_ok == 9
    assert report.messages_lost == {}  # unknown: its index is damaged too


def test_a_zero_length_record_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "z.mcap"
    with open(path, "xb") as f:
        mf = McapFile(f, compression="zstd")
        for i in range(100):
            mf.write("/hil/cycle", cycle(i), 1_000_000 * (i + 1))
        mf.flush()
        f.write(struct.pack("<BQ", 0x05, 0))  # a Message record with no body
        f.write(struct.pack("<BQ", 0x04, 0))  # a Channel record with no body
        for i in range(100, 200):
            mf.write("/hil/cycle", cycle(i), 1_000_000 * (i + 1))
        mf.flush()  # never finished: a killed run
    seqs = [r["seq"] for r in mcapio.read_records(path, "/hil/cycle")]
    assert seqs == list(range(200))
    report = mcapio.recover(path)
    assert report.messages == {"/hil/cycle": 200} and report.bad_records == 2


def test_a_bad_length_in_an_unfinished_log_resyncs_at_the_next_chunk(tmp_path: Path) -> None:
    path = _chunked_log(tmp_path / "u.mcap", finish=False)
    off, _ = _chunk_offsets(path)[4]
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, off + 1, 1 << 40)
    path.write_bytes(bytes(data))
    report = mcapio.SalvageReport(str(path))
    n = sum(1 for m in salvage(path, report) if type(m).__name__ == "Message")
    assert n == 360 and report.chunks_ok == 9
    assert "skipped" in report.summary()


# --- 4: a log lost mid-run never reports success -----------------------------------------


def _children(pid: int) -> list[int]:
    with contextlib.suppress(OSError):
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
        return [int(p) for p in text.split()]
    return []


def _start_sim(cwd: Path, duration: float, log_dir: str = "logs") -> subprocess.Popen:
    return subprocess.Popen(
        [*HIL, "sim", "--duration", str(duration), "--json", "--log-dir", log_dir],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # the signals this test does not send keep their defaults in the CLI process
        preexec_fn=default_stop_signals,
    )


def _writer_of(proc: subprocess.Popen, log_dir: Path, min_bytes: int = 50_000) -> int:
    """The writer process of a running `hil sim`, once its log has some chunks on disk."""
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no writer process / log"
        kids = _children(proc.pid)
        logs = list(log_dir.glob("*.mcap")) if log_dir.exists() else []
        if kids and logs and logs[0].stat().st_size >= min_bytes:
            return kids[0]
        time.sleep(0.01)


def test_records_dropped_behind_a_stalled_writer_fail_the_run(tmp_path: Path) -> None:
    """The writer stalled (SIGSTOP for 1.5 s) behind a 16-record queue: the loop does not
    wait for it (put_many_wait gives up after 1 s) and counts what it drops. The file is
    finished, yet records are missing from it: `hil sim` says so and exits 1."""
    import yaml

    from hil.config import config_to_dict, load_config

    d = config_to_dict(load_config("ma_hori_stable"))
    d["logging"]["queue_size"] = 16
    (tmp_path / "small_queue.yaml").write_text(yaml.safe_dump(d))
    proc = subprocess.Popen(
        [*HIL, "sim", "small_queue.yaml", "--duration", "30", "--json", "--log-dir", "logs"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_stop_signals,
    )
    writer = _writer_of(proc, tmp_path / "logs")
    os.kill(writer, signal.SIGSTOP)
    time.sleep(1.5)
    os.kill(writer, signal.SIGCONT)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)  # a stop asked for: status 0 if the log were whole
    out, err = proc.communicate(timeout=180)
    assert "Traceback" not in err, err[-3000:]
    s = json.loads(out)
    assert s["state"] == "stopped", s
    assert s["log_complete"] is True and s["log_dropped"] > 0, s
    assert proc.returncode == 1


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killing_the_writer_mid_run_fails_the_run(tmp_path: Path, sig: signal.Signals) -> None:
    """The writer killed alone mid-run (SIGTERM: it finishes the file after its 3 s grace and
    exits): records put after are lost, the loop sees the writer dead (checked once a
    second) and FAULTs, and `hil sim` says so and exits 1. The run is long enough to outlast
    the grace: hil sim runs ~10x real time here, so 40 s of run time (~4 s of wall time)
    ended inside the grace in 5 of 8 runs at load 1, the log complete, nothing lost, status 0."""
    proc = _start_sim(tmp_path, 400.0)  # the FAULT ends it ~1 s after the writer exits
    writer = _writer_of(proc, tmp_path / "logs")
    os.kill(writer, sig)  # the writer sets SIGTERM's disposition itself (finish, then exit)
    out, err = proc.communicate(timeout=180)
    assert "Traceback" not in err, err[-3000:]
    s = json.loads(out)
    assert s["state"] == "fault" and "log writer is dead" in s["reason"], s
    assert s["log_complete"] is False and s["log_dropped"] > 0, s  # the FAULT stops it within 1 s
    assert "writer" in s["log_error"]
    assert proc.returncode == 1
    (log,) = (tmp_path / "logs").glob("*.mcap")
    assert mcapio.is_complete(log) == (sig == signal.SIGTERM)


def test_the_human_summary_shows_why_the_log_is_incomplete(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [*HIL, "sim", "--duration", "30", "-q", "--log-dir", "logs"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    os.kill(_writer_of(proc, tmp_path / "logs"), signal.SIGKILL)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 1 and "Traceback" not in err
    line = next(x for x in out.splitlines() if x.strip().startswith("log "))
    assert " 0 dropped" not in line, out
    why = next(x for x in out.splitlines() if "INCOMPLETE" in x)
    assert "killed by SIGKILL" in why and "records lost" in why, out


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    path.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"no tmpfs for a disk-full test here (mount: {r.stderr.strip()})")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="mount needs root")
def test_a_full_disk_mid_run_fails_the_run_without_a_traceback(tmp_path: Path) -> None:
    with _tmpfs(tmp_path / "disk", "8m") as disk:
        proc = _start_sim(tmp_path, 6.0, str(disk))  # fits the 8 MB at the start
        _writer_of(proc, disk, min_bytes=20_000)  # a first chunk is on disk
        with open(disk / "filler", "wb") as f, contextlib.suppress(OSError):
            while True:  # someone else fills the disk
                f.write(b"\0" * 65536)
                f.flush()
        out, err = proc.communicate(timeout=180)
    assert "Traceback" not in err, err[-3000:]
    s = json.loads(out)
    # either the daemon's once-a-second check saw the disk nearly full first (a FAULT, the
    # log closed complete: tests/test_disk_full.py) or the writer hit ENOSPC (the log
    # incomplete, said so); both fail the run with status 1 and no traceback
    if s["log_complete"]:
        assert s["state"] == "fault" and "nearly full" in s["reason"], s
    else:
        assert "No space left" in s["log_error"], s
    assert proc.returncode == 1


def test_put_after_the_writer_died_counts_drops_and_close_reports_it(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, LoggingConfig(flush_interval_s=0.1))
    for i in range(100):
        sink.put("/hil/cycle", cycle(i))
    os.kill(sink.pid, signal.SIGKILL)
    deadline = time.monotonic() + 5  # the producer side notices within a second
    while sink.writer_alive():
        assert time.monotonic() < deadline
        time.sleep(0.01)
    for i in range(100, 600):
        assert sink.put("/hil/cycle", cycle(i)) is False
    assert sink.put_wait("/hil/cycle", cycle(600), None, 1.0) is False  # no 1 s wait either
    assert sink.dropped >= 501
    result = sink.close()
    assert not result.complete and "SIGKILL" in result.error
    on_disk = len(mcapio.read_records(sink.path, "/hil/cycle"))
    assert result.dropped == 601 - on_disk  # every record not on disk is counted


# --- 5: can.player on a file with a bad /can record ---------------------------------------


def test_can_player_skips_and_counts_a_bad_frame_record(tmp_path: Path) -> None:
    path = tmp_path / "frames.mcap"
    good = frame_record(can.Message(arbitration_id=0x121, data=[1, 2, 3], timestamp=1.0))
    with open(path, "xb") as f:
        mf = McapFile(f)
        mf.write("/can/rx", good, 1_000_000_000)
        mf.write("/can/rx", {"dlc": 8, "data": [1]}, 1_001_000_000)  # no arbitration id
        mf.write("/can/rx", {**good, "data": "not bytes"}, 1_002_000_000)
        mf.write("/can/tx", {**good, "arbitration_id": 0x131}, 1_003_000_000)
        mf.finish()
    r = subprocess.run(
        [sys.executable, "-m", "can.player", "-i", "virtual", "-c", "hostile", "-v"]
        + ["--ignore-timestamps", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.returncode == 0
    assert r.stdout.count("ID:") == 2 or r.stdout.count("121") + r.stdout.count("131") >= 2
    warnings = [x for x in r.stderr.splitlines() if "record" in x and "skipped" in x]
    assert len(warnings) == 1 and "/can/rx" in warnings[0], r.stderr  # one warning
    from hil.mcapio.can_plugin import MCAPReader

    reader = MCAPReader(path)
    assert [m.arbitration_id for m in reader] == [0x121, 0x131] and reader.skipped == 2


@pytest.mark.parametrize(
    "where",
    ["a_file", "a_file/sub", "/dev/null", "n" * 300],
    ids=["a_file", "a_file/sub", "/dev/null", "name_too_long"],
)
def test_a_log_folder_that_cannot_be_a_folder_is_a_config_error(tmp_path: Path, where) -> None:
    """A file (or /dev/null) where the log folder should be, or under its path, or a name
    longer than the file system's 255 bytes: status 2 naming logging.dir, before the run
    starts (they were an internal FileExistsError or OSError, status 1). A read-only mount
    is tested in tests/vcan/test_faults_vcan.py (as root in the VM); its rule in
    create_log_file, in process, by the next test."""
    (tmp_path / "a_file").write_text("not a folder")
    target = where if where.startswith("/") else str(tmp_path / where)
    r = subprocess.run(
        [*HIL, "sim", "--duration", "0.01", "--log-dir", target],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert "config error: logging.dir" in r.stderr and "Traceback" not in r.stderr
    assert (tmp_path / "a_file").read_text() == "not a folder"


def test_creating_the_log_where_the_os_refuses_is_a_config_error(tmp_path: Path) -> None:
    """create_log_file's own rule for the OSErrors that are neither FileExistsError nor
    NotADirectoryError (read-only, permission, a name too long: ENAMETOOLONG here, as root
    can write anywhere), without the free-space check that runs before it in `hil sim`."""
    from hil.mcapio.sink import create_log_file
    from hil.schema import ConfigError

    for target in (tmp_path / ("n" * 300), tmp_path / ("n" * 300 + ".mcap")):
        with pytest.raises(ConfigError) as e:
            create_log_file(target, "run")
        assert e.value.key_path == "logging.dir" and "File name too long" in str(e.value)
    assert list(tmp_path.iterdir()) == []
