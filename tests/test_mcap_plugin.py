"""The python-can `.mcap` plugin without a bus: entry points, Logger/LogReader, killed files."""

from __future__ import annotations

from importlib.metadata import entry_points
from pathlib import Path

import can
import pytest

from hil import mcapio
from hil.mcapio import schemas
from hil.mcapio.can_plugin import MCAPReader, MCAPWriter, frame_from_record, frame_record


def frames() -> list[can.Message]:
    t0 = 1765500000.0
    out = [
        can.Message(
            timestamp=t0 + i * 1e-3,
            arbitration_id=0x110 + i % 0x40,
            data=bytes([i % 256, 1, 2]),
            is_extended_id=False,
            is_rx=i % 3 != 0,
            channel="vcan0",
        )
        for i in range(200)
    ]
    out += [
        can.Message(
            timestamp=t0 + 1.0,
            arbitration_id=0x1ABCDEF0 & 0x1FFFFFFF,
            data=b"\x00" * 8,
            is_extended_id=True,
        ),
        can.Message(
            timestamp=t0 + 1.1,
            arbitration_id=0x7FF,
            is_remote_frame=True,
            dlc=4,
            is_extended_id=False,
        ),
        can.Message(
            timestamp=t0 + 1.2,
            arbitration_id=0x123,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(64)),
            is_extended_id=False,
        ),
        can.Message(
            timestamp=t0 + 1.3,
            is_error_frame=True,
            arbitration_id=0x00000004,
            dlc=8,
            data=b"\x00\x08\x00\x00\x00\x00\x00\x00",
        ),
    ]
    return out


def same(a: can.Message, b: can.Message) -> bool:
    return a.equals(b, timestamp_delta=1e-6, check_channel=True, check_direction=True)


def test_entry_points_register_the_plugin_for_dot_mcap() -> None:
    writers = {ep.name: ep.value for ep in entry_points(group="can.io.message_writer")}
    readers = {ep.name: ep.value for ep in entry_points(group="can.io.message_reader")}
    assert writers.get(".mcap") == "hil.mcapio.can_plugin:MCAPWriter"
    assert readers.get(".mcap") == "hil.mcapio.can_plugin:MCAPReader"


def test_can_logger_and_log_reader_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "bus.mcap"
    sent = frames()
    writer = can.Logger(str(path))
    assert isinstance(writer, MCAPWriter)
    with writer:
        for m in sent:
            writer(m)
    assert writer.file_size() > 0
    reader = can.LogReader(str(path))
    assert isinstance(reader, MCAPReader)
    with reader:
        got = list(reader)
    assert len(got) == len(sent) and all(same(a, b) for a, b in zip(sent, got, strict=True))
    # the same /can/* schema the daemon writes, valid against it
    log = mcapio.LogReader(path)
    assert log.complete
    chans = log.channels()
    assert chans["/can/rx"][0] == chans["/can/tx"][0] == "hil.CanFrame"
    by_topic = log.by_topic()
    assert len(by_topic["/can/tx"]) == sum(not m.is_rx for m in sent)
    for topic in ("/can/rx", "/can/tx"):
        for rec in by_topic[topic]:
            assert schemas.validate(rec, schemas.CAN_FRAME) == []


def test_frame_record_round_trip() -> None:
    for m in frames():
        rec = frame_record(m)
        assert rec["direction"] == ("rx" if m.is_rx else "tx")
        assert same(m, frame_from_record(rec))


def test_player_reads_a_killed_loggers_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    with MCAPWriter(str(path), flush_interval_s=1e-9) as w:  # a chunk per frame
        for m in frames():
            w(m)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    got = list(can.LogReader(str(cut)))
    assert 100 < len(got) < len(frames())
    assert all(same(a, b) for a, b in zip(frames(), got, strict=False))


def test_writer_refuses_append_and_existing_files(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with pytest.raises(ValueError, match="append"):
        can.Logger(str(path), append=True)
    MCAPWriter(str(path)).stop()
    with pytest.raises(FileExistsError):
        MCAPWriter(str(path))


def _default_stop_signals() -> None:
    """In the child, before exec: SIGINT and SIGTERM at their defaults, unblocked.

    A suite run as a background job (``make test &``, ``nohup``) has SIGINT ignored, and
    exec keeps SIG_IGN (``restore_signals`` does not touch SIGINT): a Python child then
    never raises KeyboardInterrupt. The test signals the child, so it sets what it relies on.
    """
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))


def test_python_m_can_logger_writes_a_finished_mcap(tmp_path: Path) -> None:
    """The real `python -m can.logger -f x.mcap` process (virtual bus: no frames, no vcan)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "logger.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "virtual", "-c", "hil-test", "-f", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=_default_stop_signals,  # SIGINT must raise KeyboardInterrupt in the child
    )
    deadline = time.monotonic() + 60
    while not (path.exists() and path.stat().st_size > 0):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    log = mcapio.LogReader(path)
    assert log.complete and list(log.messages()) == []
    assert "python-can plugin" in log.metadata()["hil"]["writer"]
