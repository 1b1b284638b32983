"""Log rotation (issue 10, long runs): a run's log as complete MCAP parts, read back with the
``mcap`` package's own readers; no record lost or duplicated between parts, a cycle's
``put_many`` never split, a SIGKILLed writer leaves every closed part complete."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Footer, Message
from mcap.stream_reader import StreamReader

from hil import mcapio
from hil.config import LoggingConfig
from hil.mcapio.parts import first_part_name, part_path
from hil.mcapio.sink import create_log_file
from hil.mcapio.topics import CAN_RX, CAN_TX, CONFIG, CYCLE, PLANT_STATE

#: small limits (below the config loader's bounds: LoggingConfig built directly)
ROTATE_BYTES = 60_000


def cycle_items(n: int) -> list[tuple[str, dict, int]]:
    """One sim cycle's 5 records, as the loop hands them off (seq n)."""
    t = 1_000_000 * (n + 1)
    frame = {"arbitration_id": 0x80, "is_extended_id": False, "dlc": 8, "data": [n % 256] * 8}
    return [
        (CAN_TX, {**frame, "direction": "tx", "channel": None, "timestamp_s": n * 1e-3}, t),
        (CAN_RX, {**frame, "direction": "rx", "channel": "c", "timestamp_s": n * 1e-3}, t),
        (PLANT_STATE, {"seq": n, "plant_time_s": n * 1e-3, "motor_speed_rad_s": n * 0.37}, t),
        (CAN_TX, {**frame, "direction": "tx", "channel": None, "timestamp_s": n * 1e-3}, t),
        (CYCLE, {"seq": n, "speed_rad_s": n * 0.37 + 1e-9 * n * n, "state": "running"}, t),
    ]


def records_of(path: Path) -> list[Footer | Message | object]:
    """Every record of a file through the mcap package's StreamReader (CRCs checked)."""
    with open(path, "rb") as f:
        return list(StreamReader(f, validate_crcs=True).records)


def read_part(path: Path) -> tuple[dict[str, list[dict]], dict[str, dict[str, str]]]:
    """A part on its own, through its summary (the mcap package's seeking reader)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, path
        by_topic: dict[str, list[dict]] = {}
        for _schema, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
        assert summary.statistics.message_count == sum(map(len, by_topic.values()))
        assert {c.topic for c in summary.channels.values()} == set(by_topic)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert isinstance(records_of(path)[-1], Footer)  # finished: footer and closing magic
    return by_topic, meta


def check_parts(parts: list[Path], n_cycles: int, config: dict | None = None) -> None:
    seqs: list[int] = []
    for k, path in enumerate(parts):
        assert path == part_path(parts[0], k)
        by_topic, meta = read_part(path)
        cyc = [r["seq"] for r in by_topic.get(CYCLE, [])]
        # a cycle's records were handed off together and stay together
        assert [r["seq"] for r in by_topic.get(PLANT_STATE, [])] == cyc
        assert len(by_topic.get(CAN_TX, [])) == 2 * len(cyc) == 2 * len(by_topic.get(CAN_RX, []))
        seqs += cyc
        part = meta["hil.part"]
        assert int(part["part"]) == k
        assert part["previous"] == (parts[k - 1].name if k else "")
        assert "project_version" in meta["hil"] and meta["run"] == {"rig": "r1"}
        if config is not None and k:
            assert json.loads(part["config"]) == config
        close = meta["hil.log_close"]
        assert json.loads(close["records_written"]) == 5 * len(cyc) + (
            1 if k == 0 and config else 0
        )
        if k < len(parts) - 1:
            assert close["close_reason"] == "rotated" and close["next"] == parts[k + 1].name
    assert seqs == list(range(n_cycles))  # contiguous across files, none lost or duplicated


@pytest.mark.parametrize("writer", ["process", "thread", "inline"])
def test_rotation_by_size_keeps_every_record_once(tmp_path: Path, writer: str) -> None:
    cfg = LoggingConfig(rotate_bytes=ROTATE_BYTES, flush_interval_s=0.05)
    n = 6000
    config = mcapio.config_record({"name": "x", "logging": {"rotate_bytes": ROTATE_BYTES}})
    with mcapio.open_sink(
        tmp_path, cfg, run_name="rot", metadata={"rig": "r1"}, writer=writer
    ) as sink:
        assert sink.put(CONFIG, config, 1)
        for i in range(n):
            assert sink.put_many_wait(cycle_items(i), 10.0)
    res = sink.close()
    assert res.complete and res.dropped == 0, res
    assert len(res.parts) >= 3, res.parts
    assert res.parts == sorted(tmp_path.glob("rot_*-part*.mcap"))
    assert res.parts[0] == sink.path and sink.path.name.endswith("-part000.mcap")
    assert res.counts[CYCLE] == n and res.records_written == 5 * n + 1
    check_parts(res.parts, n, config)
    for p in res.parts[:-1]:
        size = p.stat().st_size
        assert ROTATE_BYTES <= size <= ROTATE_BYTES + (1 << 20), (p, size)


def test_rotation_by_time(tmp_path: Path) -> None:
    cfg = LoggingConfig(rotate_s=0.25, flush_interval_s=0.05)
    with mcapio.open_sink(tmp_path, cfg, run_name="rt", metadata={"rig": "r1"}) as sink:
        n = 0
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            assert sink.put_many_wait(cycle_items(n), 10.0)
            n += 1
            time.sleep(0.001)
    res = sink.close()
    assert res.complete, res
    assert 3 <= len(res.parts) <= 7, res.parts
    check_parts(res.parts, n)


def test_no_rotation_keeps_the_plain_name(tmp_path: Path) -> None:
    with mcapio.open_sink(tmp_path, LoggingConfig(), run_name="plain") as sink:
        assert sink.put_many(cycle_items(0))
    res = sink.close()
    assert res.parts == [sink.path] and "-part" not in sink.path.name
    _, meta = read_part(sink.path)
    assert "hil.part" not in meta


def test_a_killed_writer_leaves_every_closed_part_complete(tmp_path: Path) -> None:
    cfg = LoggingConfig(rotate_bytes=ROTATE_BYTES, flush_interval_s=0.05)
    sink = mcapio.open_sink(tmp_path, cfg, run_name="kill", metadata={"rig": "r1"})
    n = 0
    deadline = time.monotonic() + 60
    while sink._ring.parts < 4 and time.monotonic() < deadline:  # the writer is in part 3
        assert sink.put_many_wait(cycle_items(n), 10.0)
        n += 1
    for i in range(n, n + 300):  # some records in flight in the last part
        sink.put_many(cycle_items(i))
    os.kill(sink.pid, signal.SIGKILL)
    res = sink.close()
    assert not res.complete and "SIGKILL" in res.error
    assert len(res.parts) >= 4 and res.parts == sorted(tmp_path.glob("kill_*-part*.mcap"))
    closed, last = res.parts[:-1], res.parts[-1]
    seqs: list[int] = []
    for path in closed:  # each complete on its own
        by_topic, _ = read_part(path)
        seqs += [r["seq"] for r in by_topic[CYCLE]]
    assert seqs == list(range(len(seqs))) and len(seqs) > 0
    # the open part is torn, and still read through this project's recovery path
    assert not isinstance(records_of_prefix(last), Footer)
    tail = [r["seq"] for r in mcapio.read_records(last, CYCLE)]
    assert tail == list(range(len(seqs), len(seqs) + len(tail)))


def records_of_prefix(path: Path) -> object:
    """The last record the mcap StreamReader reads before the file ends (torn or not)."""
    last = None
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                last = rec
        except Exception:
            pass
    return last


def test_part_names(tmp_path: Path) -> None:
    assert first_part_name("run_20261218T120626.306348Z.mcap") == (
        "run_20261218T120626.306348Z-part000.mcap"
    )
    first = tmp_path / "a-1-part000.mcap"
    assert part_path(first, 7).name == "a-1-part007.mcap"
    assert part_path(first, 1234).name == "a-1-part1234.mcap"
    with pytest.raises(ValueError, match="first part"):
        part_path(tmp_path / "a.mcap", 1)
    path, fd = create_log_file(tmp_path / "given.mcap", None, rotated=True)
    os.close(fd)
    assert path.name == "given-part000.mcap"
    path, fd = create_log_file(tmp_path, "r", rotated=True)
    os.close(fd)
    assert path.name.startswith("r_") and path.name.endswith("Z-part000.mcap")


def test_parts_reader_reads_a_rotated_run_as_one_log(tmp_path: Path) -> None:
    cfg = LoggingConfig(rotate_bytes=ROTATE_BYTES, flush_interval_s=0.05)
    with mcapio.open_sink(tmp_path, cfg, run_name="pr", writer="inline") as sink:
        for i in range(4000):  # >= 3 parts with room (a part closes near 225 kB)
            assert sink.put_many(cycle_items(i))
    res = sink.close()
    assert len(res.parts) >= 3
    for any_part in (res.parts[0], res.parts[-1]):
        assert mcapio.parts_of(any_part) == res.parts
    log = mcapio.PartsReader(res.parts)
    assert log.complete
    assert [r["seq"] for r in log.records(CYCLE)] == list(range(4000))
    assert len(log.by_seq(PLANT_STATE)) == 4000
    assert set(log.channels()) == {CYCLE, PLANT_STATE, CAN_RX, CAN_TX}
    assert mcapio.parts_of(tmp_path / "plain.mcap") == [tmp_path / "plain.mcap"]
