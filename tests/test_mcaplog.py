"""The MCAP sink: round trip through the real mcap reader, drops, kills, recovery, the CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from hil import mcapio
from hil.cli import main
from hil.config import DEFAULT_CONFIG, LoggingConfig, load_config
from hil.mcapio import schemas
from hil.mcapio.filewriter import McapFile
from hil.mcapio.sink import ProcessSink, create_log_file
from hil.schema import ConfigError

FAST = LoggingConfig(queue_size=4096, flush_interval_s=0.1)


def cycle(seq: int, **extra: object) -> dict:
    return {
        "seq": seq,
        "t_deadline_ns": 1_000_000 * seq,
        "t_wake_ns": 1_000_000 * seq + 37_000,
        "count": 8 * seq - 3,
        "speed_rad_s": 0.785 * seq,
        "setpoint_rad_s": 50.0,
        "command_raw": 4.2,
        "command_applied": 3.84,
        "saturated": True,
        "anti_windup_active": seq % 2 == 0,
        "lateness_us": 37.0,
        "flags": 1,
        **extra,
    }


def sample_records() -> dict[str, list[dict]]:
    cfg = load_config(DEFAULT_CONFIG)
    return {
        "/hil/cycle": [cycle(i) for i in range(50)]
        + [cycle(50, speed_rad_s=math.nan, command_raw=math.inf, unknown_future_field="ok")],
        "/can/rx": [
            {
                "timestamp_s": 1765500000.000123,
                "arbitration_id": 0x121,
                "is_extended_id": False,
                "is_remote_frame": False,
                "is_error_frame": False,
                "is_fd": False,
                "bitrate_switch": False,
                "error_state_indicator": False,
                "dlc": 8,
                "data": [1, 2, 3, 4, 5, 6, 7, 255],
                "direction": "rx",
                "channel": "vcan0",
            }
        ],
        "/can/tx": [
            {
                "timestamp_s": 1765500000.0002,
                "arbitration_id": 0x1ABCDE,
                "is_extended_id": True,
                "dlc": 2,
                "data": [0, 9],
                "direction": "tx",
            }
        ],
        "/hil/config": [
            mcapio.config_record(cfg, 0),
            mcapio.config_record(cfg, 1, changed=["x"]),
        ],
        "/hil/events": [schemas.event("info", "started"), schemas.event("error", "fault", line=3)],
        "/hil/stats": [{"cycles": 1000, "lateness_p99_us": 80.5, "log_dropped": 0}],
        "/plant/state": [
            {"seq": i, "plant_time_s": i * 1e-3, "omega_rad_s": [0.1, 0.2, -0.3]} for i in range(5)
        ],
    }


def equal(a: object, b: object) -> bool:
    """Deep equality where NaN equals NaN and tuples equal lists (JSON has no tuples)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b and type(a) is type(b)


def read_raw(path: Path) -> tuple[dict, dict[str, list[dict]], list]:
    """With the mcap library only: channels (topic -> (schema, message encoding)), raw JSON."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "finished files have a summary"
        chans = {
            c.topic: (summary.schemas[c.schema_id], c.message_encoding)
            for c in summary.channels.values()
        }
        raw: dict[str, list[dict]] = {}
        for _s, ch, msg in reader.iter_messages(log_time_order=False):
            raw.setdefault(ch.topic, []).append(json.loads(msg.data))
        meta = list(reader.iter_metadata())
        # the summary agrees with the data; the message indexes and CRCs check out
        stats = summary.statistics
        assert stats.message_count == sum(map(len, raw.values()))
        for cid, ch in summary.channels.items():
            assert stats.channel_message_counts.get(cid, 0) == len(raw.get(ch.topic, []))
        in_time_order = [m.log_time for _s, _c, m in reader.iter_messages(log_time_order=True)]
        assert in_time_order == sorted(in_time_order) and len(in_time_order) == stats.message_count
    with open(path, "rb") as f:
        streamed = StreamReader(f, validate_crcs=True).records
        assert sum(isinstance(r, Message) for r in streamed) == stats.message_count
    return chans, raw, meta


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_round_trip_through_the_mcap_reader(tmp_path: Path, writer: str) -> None:
    records = sample_records()
    with mcapio.open_sink(
        tmp_path, FAST, run_name="rt", metadata={"rig": "bench 1"}, writer=writer
    ) as sink:
        for topic, recs in records.items():
            for r in recs:
                assert sink.put(topic, r)
    assert sink.dropped == 0
    assert sink.path.name.startswith("rt_") and sink.path.suffix == ".mcap"
    chans, raw, meta = read_raw(sink.path)
    assert set(chans) == set(records)
    for topic, (schema, encoding) in chans.items():
        assert encoding == "json" and schema.encoding == "jsonschema"
        assert schema.name == schemas.TOPIC_SCHEMAS[topic]["title"]
        stored = json.loads(schema.data)
        assert stored == schemas.TOPIC_SCHEMAS[topic]
        assert len(raw[topic]) == len(records[topic])
        for rec in raw[topic]:
            assert schemas.validate(rec, stored) == [], (topic, rec)
    assert raw["/hil/events"][0]["level"] == 2 and raw["/hil/events"][1]["level"] == 4
    # values equal after decoding, NaN/inf included
    got = mcapio.LogReader(sink.path).by_topic()
    for topic, recs in records.items():
        for want, have in zip(recs, got[topic], strict=True):
            assert equal(want, have), (topic, want, have)
    # file metadata: versions, host, CPU, git when known, the caller's metadata
    names = {m.name: m.metadata for m in meta}
    hil = names["hil"]
    for key in ("project_version", "python", "numpy", "blas", "host", "cpu", "git_revision"):
        assert key in hil
    assert hil["writer"] == writer
    assert names["run"] == {"rig": "bench 1"}
    assert json.loads(names["hil.log_close"]["dropped"]) == 0


def test_nan_is_omitted_with_a_flag_and_round_trips(tmp_path: Path) -> None:
    rec = {"seq": 1, "speed_rad_s": math.nan, "x": [1.0, -math.inf], "nested": {"a": math.inf}}
    with mcapio.open_sink(tmp_path / "nan.mcap", FAST, writer="inline") as sink:
        sink.put("/hil/cycle", rec)
    _, raw, _ = read_raw(sink.path)
    (written,) = raw["/hil/cycle"]
    assert "speed_rad_s" not in written and written["x"] == [1.0, None]  # a list keeps places
    assert written["nested"] == {}
    assert written["nonfinite"] == {"speed_rad_s": "nan", "x[1]": "-inf", "nested.a": "inf"}
    (back,) = mcapio.read_records(sink.path, "/hil/cycle")
    assert math.isnan(back["speed_rad_s"]) and back["x"][1] == -math.inf
    assert back["nested"]["a"] == math.inf and "nonfinite" not in back
    assert schemas.validate(written, schemas.CYCLE) == []


def test_numpy_values_and_unknown_topics_are_accepted(tmp_path: Path) -> None:
    with mcapio.open_sink(tmp_path, FAST) as sink:
        assert sink.put("/hil/cycle", {"seq": 3, "speed_rad_s": np.float64(2.5), "v": np.arange(3)})
        assert sink.put("/my/new/topic", {"anything": 1})
    got = mcapio.LogReader(sink.path).by_topic()
    assert got["/hil/cycle"] == [{"seq": 3, "speed_rad_s": 2.5, "v": [0, 1, 2]}]
    assert got["/my/new/topic"] == [{"anything": 1}]
    assert mcapio.LogReader(sink.path).channels()["/my/new/topic"][0] == "hil.Record"


def _stopped(pid: int) -> bool:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "T"


def test_full_queue_drops_and_counts_and_never_blocks(tmp_path: Path) -> None:
    cfg = LoggingConfig(queue_size=64, flush_interval_s=0.1)
    sink = mcapio.open_sink(tmp_path, cfg)
    os.kill(sink.pid, signal.SIGSTOP)  # a stalled writer
    try:
        deadline = time.monotonic() + 10
        while not _stopped(sink.pid):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        results: list[bool] = []
        t = threading.Thread(
            target=lambda: results.extend(sink.put("/hil/cycle", cycle(i)) for i in range(1000))
        )
        t.start()
        t.join(timeout=30)
        assert not t.is_alive(), "put blocked on a stalled writer"
        assert results.count(True) == 64 and results[:64] == [True] * 64
        assert sink.dropped == 1000 - 64
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    result = sink.close()
    assert result.complete and result.dropped == 936 and not result.whole
    got = mcapio.LogReader(sink.path).by_topic()
    assert [r["seq"] for r in got["/hil/cycle"]] == list(range(64))
    drops = [e for e in got["/hil/events"] if "dropped" in e["message"]]
    assert drops and "936" in drops[-1]["message"] and drops[-1]["level"] == 3
    assert sink.put("/hil/cycle", cycle(0)) is False and sink.dropped == 937
    assert sink.close() is result  # idempotent


PRODUCER = textwrap.dedent(
    """
    import mmap, struct, sys, time
    from hil.config import LoggingConfig
    from hil.mcapio import open_sink
    sink = open_sink(sys.argv[1], LoggingConfig(flush_interval_s=float(sys.argv[2])))
    # the producer's timeline: slot seq holds the log time (epoch ns) of record seq's put
    timeline_file = open(sys.argv[3], "r+b")
    timeline = mmap.mmap(timeline_file.fileno(), 0)
    slots = len(timeline) // 8
    print(sink.path, sink.pid, flush=True)
    seq = 0
    next_t = time.monotonic()
    while sink.writer_alive():
        t = time.time_ns()
        sink.put("/hil/cycle", {"seq": seq, "speed_rad_s": seq * 0.1, "setpoint_rad_s": 50.0}, t)
        sink.put("/can/tx", {"arbitration_id": 0x131, "is_extended_id": False, "dlc": 8,
                             "data": [seq & 255] * 8, "direction": "tx"}, t)
        struct.pack_into("<q", timeline, 8 * (seq % slots), t)
        if seq % 100 == 0:
            print(seq, flush=True)
        seq += 1
        next_t += 0.001
        time.sleep(max(0.0, next_t - time.monotonic()))
    print("writer dead", seq, flush=True)
    result = sink.close()
    print("closed", result.complete, result.error.replace(" ", "_") or "-", flush=True)
    """
)
#: the timeline's slots: 200 s at 1 kHz, far more than a test runs
TIMELINE_SLOTS = 200_000


def _start_producer(tmp_path: Path, flush_s: float) -> tuple[subprocess.Popen, Path, int, Path]:
    """The producer, once it has put about a second of records; its path, writer pid and
    timeline file (:func:`_put_times`)."""
    timeline = tmp_path / "timeline.bin"
    timeline.write_bytes(bytes(8 * TIMELINE_SLOTS))
    proc = subprocess.Popen(
        [sys.executable, "-c", PRODUCER, str(tmp_path), str(flush_s), str(timeline)],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    path, writer_pid = proc.stdout.readline().split()
    while int(proc.stdout.readline()) < 1000:  # about a second of records
        pass
    return proc, Path(path), int(writer_pid), timeline


def _put_times(timeline: Path) -> np.ndarray:
    """Log times (epoch ns) of the records the producer put, by seq."""
    t = np.frombuffer(timeline.read_bytes(), "<i8")
    return t[: np.flatnonzero(t)[-1] + 1]


#: What a SIGKILL may lose beyond the flush interval when the writer gets a CPU: its
#: wake-up (IDLE_S = 5 ms), a chunk's serialisation and write. Time the writer (or this
#: test's poller) spent runnable but waiting for a CPU (a loaded machine) is measured
#: (/proc/PID/schedstat) and added to the bound, not guessed into the margin.
FLUSH_MARGIN_S = 0.05


def _run_delay_s(pid: int) -> float:
    """Time ``pid`` spent runnable waiting for a CPU so far (/proc/PID/schedstat), s."""
    return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) / 1e9


def _waited_s(writer_pid: int) -> float:
    """The writer's and this process's CPU wait so far, s."""
    return _run_delay_s(writer_pid) + _run_delay_s(os.getpid())


def _flushes(
    path: Path, writer_pid: int, count: int, flush_s: float, timeout_s: float = 30.0
) -> list[tuple[float, float]]:
    """``(monotonic time, _waited_s)`` at ``count`` growths of the file (each a chunk the
    writer flushed: nothing else grows it while the producer runs)."""
    seen: list[tuple[float, float]] = []
    size = path.stat().st_size
    deadline = time.monotonic() + timeout_s
    while len(seen) < count:
        assert time.monotonic() < deadline, f"the log grew {len(seen)} times in {timeout_s} s"
        now_size = path.stat().st_size
        if now_size != size:
            now = time.monotonic()
            if not seen or now - seen[-1][0] > flush_s / 4:  # one flush may take two writes
                seen.append((now, _waited_s(writer_pid)))
            size = now_size
        time.sleep(0.0005)
    return seen


def _kill_after_a_flush(path: Path, writer_pid: int, flush_s: float, phase: float) -> float:
    """Return at ``phase`` flush intervals after a flush of the writer (the moment the caller
    kills at) with the CPU wait since the flush before it (added to the loss bound). The
    flush times are the poller's view of the file's growth: a poller stalled on a busy disk
    sees them late, so the spacing is not asserted, only the loss at the kill."""
    seen = _flushes(path, writer_pid, 3, flush_s)
    time.sleep(max(0.0, seen[-1][0] + phase * flush_s - time.monotonic()))
    return _waited_s(writer_pid) - seen[-2][1]


def _last_on_disk(path: Path) -> int:
    with open(path, "rb") as f:
        return max(m.log_time for _s, _c, m in make_reader(f).iter_messages())


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


def test_sigkill_of_producer_and_writer_loses_at_most_the_flush_interval(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Both processes SIGKILLed just before the writer's next flush is due (the most a kill
    can lose): what reached disk ends at most the flush interval + FLUSH_MARGIN_S (+ the
    CPU wait measured) before the last record the producer put (its own timeline: a producer
    descheduled on a loaded machine puts nothing, which is no loss of the log)."""
    flush_s = 0.1
    proc, path, writer_pid, timeline = _start_producer(tmp_path, flush_s)
    waited = _kill_after_a_flush(path, writer_pid, flush_s, 0.95)
    os.killpg(proc.pid, signal.SIGKILL)  # the daemon's process group: producer and writer
    proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while not _gone(writer_pid):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert not mcapio.is_complete(path)
    with pytest.raises(Exception), open(path, "rb") as f:  # noqa: B017 - unreadable as it is
        list(make_reader(f).iter_messages())
    r = _hil(capsys, "log", "recover", str(path))
    assert r.returncode == 0, r.stderr
    out = mcapio.recovered_path(path)
    assert out.exists() and "unfinished" in r.stdout and "lost" in r.stdout
    chans, raw, meta = read_raw(out)  # a valid, finished MCAP
    seqs = [rec["seq"] for rec in raw["/hil/cycle"]]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 500
    assert len(raw["/can/tx"]) in (len(seqs), len(seqs) - 1)
    put = _put_times(timeline)
    last = _last_on_disk(out)
    assert last == put[seqs[-1]]  # the log times are the producer's
    lost_s = (put[-1] - last) / 1e9
    assert lost_s <= flush_s + FLUSH_MARGIN_S + waited, (
        f"lost {lost_s:.3f} s of records with a {flush_s} s flush interval "
        f"(CPU wait {waited:.3f} s)"
    )
    assert "hil.recovered" in {m.name for m in meta}
    # the project's reader opens the killed file itself through the same path
    assert [r["seq"] for r in mcapio.read_records(path, "/hil/cycle")] == seqs
    plant_like = mcapio.LogReader(path).by_seq("/hil/cycle")
    assert list(plant_like) == seqs and plant_like[seqs[-1]]["speed_rad_s"] == seqs[-1] * 0.1


def test_sigkill_of_the_writer_alone_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    """The writer SIGKILLed alone, 1.7 intervals after a flush (a flush interval twice as long
    would have lost more than the bound here): the producer sees writer_alive() False and
    its close() reports an unfinished file; what reached disk ends at most the flush interval
    + FLUSH_MARGIN_S (+ the CPU wait measured) before the kill, and the file recovers."""
    flush_s = 0.1
    proc, path, writer_pid, timeline = _start_producer(tmp_path, flush_s)
    waited = _kill_after_a_flush(path, writer_pid, flush_s, 1.7)
    t_kill = time.time_ns()
    os.kill(writer_pid, signal.SIGKILL)
    out, _ = proc.communicate(timeout=60)  # the producer notices, closes and exits
    assert proc.returncode == 0
    dead = next(line for line in out.splitlines() if line.startswith("writer dead"))
    closed = out.splitlines()[-1].split()
    assert closed[:2] == ["closed", "False"] and "exited" in closed[2], out[-300:]
    assert not mcapio.is_complete(path)
    report = mcapio.recover(path)
    assert not report.complete
    recovered = mcapio.recovered_path(path)
    assert mcapio.is_complete(recovered)
    seqs = [r["seq"] for r in mcapio.read_records(recovered, "/hil/cycle")]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 1000
    assert seqs[-1] < int(dead.split()[2])
    put = _put_times(timeline)
    before_kill = put[put <= t_kill]
    last = _last_on_disk(recovered)
    assert last == put[seqs[-1]]
    lost_s = (before_kill.max() - last) / 1e9
    assert lost_s <= flush_s + FLUSH_MARGIN_S + waited, (
        f"lost {lost_s:.3f} s of records with a {flush_s} s flush interval "
        f"(CPU wait {waited:.3f} s)"
    )


def test_writer_finishes_the_file_when_the_producer_is_killed(tmp_path: Path) -> None:
    proc, path, writer_pid, _ = _start_producer(tmp_path, 0.5)
    proc.send_signal(signal.SIGKILL)  # the producer only: the writer sees its socket close
    proc.wait(timeout=10)
    deadline = time.monotonic() + 30
    while not _gone(writer_pid):
        assert time.monotonic() < deadline, "writer did not finish after its producer died"
        time.sleep(0.02)
    assert mcapio.is_complete(path)
    chans, raw, meta = read_raw(path)
    seqs = [rec["seq"] for rec in raw["/hil/cycle"]]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 1000
    close = {m.name: m.metadata for m in meta}["hil.log_close"]
    assert close["close_reason"] == "parent gone"


def test_close_after_the_writer_was_killed_reports_an_unfinished_file(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, FAST)
    for i in range(200):
        sink.put("/hil/cycle", cycle(i))
    deadline = time.monotonic() + 60
    while len(mcapio.read_records(sink.path, "/hil/cycle")) < 200:  # flushed: on disk
        assert time.monotonic() < deadline
        time.sleep(0.01)
    os.kill(sink.pid, signal.SIGKILL)
    result = sink.close()
    assert not result.complete and result.error
    assert [r["seq"] for r in mcapio.read_records(sink.path, "/hil/cycle")] == list(range(200))


def _small_log(tmp_path: Path) -> Path:
    """300 cycles and plant states in many small lz4 chunks."""
    path = tmp_path / "small.mcap"
    with open(path, "xb") as f:
        mf = McapFile(f, compression="lz4", chunk_size=2000, metadata={"hil": {"x": "y"}})
        for i in range(300):
            mf.write("/hil/cycle", cycle(i), 1_000_000 * i)
            mf.write("/plant/state", {"seq": i, "plant_time_s": i * 1e-3}, 1_000_000 * i)
        mf.finish()
    return path


def test_reader_and_recover_handle_a_file_cut_anywhere(tmp_path: Path) -> None:
    path = _small_log(tmp_path)
    data = path.read_bytes()
    full = mcapio.read_records(path, "/hil/cycle")
    assert len(full) == 300
    previous = -1
    for i, cut in enumerate(np.linspace(0, len(data) - 1, 37).astype(int)):
        part = tmp_path / f"cut{i}.mcap"
        part.write_bytes(data[:cut])
        if cut < 8:  # killed before the header: reads as empty, recovers to an empty file
            assert list(mcapio.LogReader(part).messages()) == []
            mcapio.recover(part)
            assert mcapio.is_complete(mcapio.recovered_path(part))
            continue
        got = mcapio.read_records(part, "/hil/cycle")
        assert got == full[: len(got)]  # a prefix, never garbage
        assert len(got) >= previous
        previous = len(got)
        report = mcapio.recover(part)
        assert not report.complete and report.lost_bytes >= 0
        again = mcapio.read_records(mcapio.recovered_path(part), "/hil/cycle")
        assert again == got and mcapio.is_complete(mcapio.recovered_path(part))
    assert previous > 250  # the last cut loses only the final bytes
    (tmp_path / "text.mcap").write_bytes(b"hello, not an MCAP file")
    with pytest.raises(ValueError, match="not an MCAP"):
        list(mcapio.LogReader(tmp_path / "text.mcap").messages())


def test_log_file_names_never_overwrite(tmp_path: Path) -> None:
    a = mcapio.open_sink(tmp_path, FAST, run_name="same", writer="inline")
    b = mcapio.open_sink(tmp_path, FAST, run_name="same", writer="inline")
    a.close()
    b.close()
    assert a.path != b.path and a.path.exists() and b.path.exists()
    with pytest.raises(ConfigError, match="never overwritten"):
        mcapio.open_sink(a.path, FAST)
    assert mcapio.LogReader(a.path).complete


def test_free_disk_check_refuses_a_run_that_cannot_fit(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="MB free"):
        mcapio.open_sink(tmp_path / "d", FAST, duration_s=1e12)
    assert not (tmp_path / "d").exists() or not any((tmp_path / "d").iterdir())
    assert mcapio.check_free_space(tmp_path, 60.0) > 0  # fits even a VM's small /tmp


#: The estimate's bytes per cycle may differ from a real log's by this share: compression
#: varies with content (wall-clock fields differ per run and machine; the DC motor config's
#: log takes ~300 bytes per cycle where the default's takes ~373), so the constants are a
#: measurement of the default config, and the factor SPACE_MARGIN covers the rest.
ESTIMATE_REL_TOL = 0.10


@pytest.mark.parametrize("frames", [True, False])
def test_free_disk_estimate_is_the_bytes_per_cycle_of_a_real_log(
    tmp_path: Path, capsys, frames: bool
) -> None:
    """A 5 s `hil sim` (default config, process writer, zstd): its file size per cycle
    against the per-cycle slope of ``expected_log_bytes`` (margin taken out)."""
    import yaml

    from hil.mcapio.sink import SPACE_MARGIN

    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data.setdefault("logging", {}).update(frames=frames, writer="process", compression="zstd")
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump(data))
    args = ("sim", str(config), "--duration", "5", "--json", "-q", "--log-dir", str(tmp_path))
    r = _hil(capsys, *args)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["log_complete"] and s["log_dropped"] == 0
    size = Path(s["log"]).stat().st_size
    measured = size / s["cycles"]

    def expected(duration_s: float) -> int:
        return mcapio.expected_log_bytes(duration_s, frames=frames)

    est_per_cycle = (expected(10.0) - expected(5.0)) / 5000 / SPACE_MARGIN
    assert size <= expected(5.0) - expected(0.0)  # covered without the fixed 1 MiB
    assert abs(est_per_cycle - measured) <= ESTIMATE_REL_TOL * measured, (est_per_cycle, measured)


def test_disabled_logging_writes_nothing(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, LoggingConfig(enabled=False))
    assert sink.put("/hil/cycle", cycle(0)) and sink.path is None
    sink.close()
    assert list(tmp_path.iterdir()) == []


def test_events_have_the_foxglove_log_shape() -> None:
    e = schemas.event("warning", "late", name="hil.loop", time_ns=1_500_000_000_123, line=7)
    assert e["timestamp"] == {"sec": 1500, "nsec": 123} and e["level"] == 3
    assert schemas.validate(e, schemas.FOXGLOVE_LOG) == []
    assert schemas.validate({**e, "level": 9}, schemas.FOXGLOVE_LOG)
    assert schemas.validate({**e, "message": 3}, schemas.FOXGLOVE_LOG)
    with pytest.raises(KeyError):
        schemas.event("loud", "x")


def _hil(capsys: pytest.CaptureFixture, *args: str) -> subprocess.CompletedProcess:
    """The real `hil` CLI entry point, in this process (interpreter start-up is slow here)."""
    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


def test_hil_log_info_reports_channels_counts_and_gaps(tmp_path: Path, capsys) -> None:
    with mcapio.open_sink(tmp_path / "g.mcap", FAST, writer="inline") as sink:
        for i in [*range(100), *range(105, 200)]:
            sink.put("/hil/cycle", cycle(i), log_time_ns=1_000_000 * i)
        sink.put("/hil/events", schemas.event("info", "x"), log_time_ns=0)
    r = _hil(capsys, "log", "info", str(sink.path))
    assert r.returncode == 0, r.stderr
    assert "/hil/cycle" in r.stdout and "195" in r.stdout and "foxglove.Log" in r.stdout
    assert "5 seq missing" in r.stdout and "seq 100..104" in r.stdout
    info = json.loads(_hil(capsys, "log", "info", "--json", str(sink.path)).stdout)
    cyc = next(c for c in info["channels"] if c["topic"] == "/hil/cycle")
    assert cyc["count"] == 195 and cyc["seq_missing"] == 5 and cyc["time_gap_count"] == 1
    assert abs(info["duration_s"] - 0.199) < 1e-9
    assert _hil(capsys, "log", "info", str(tmp_path / "missing.mcap")).returncode == 2


def test_hil_log_recover_refuses_to_overwrite(tmp_path: Path, capsys) -> None:
    path = _small_log(tmp_path)
    (tmp_path / "cut.mcap").write_bytes(path.read_bytes()[:-100])
    assert _hil(capsys, "log", "recover", str(tmp_path / "cut.mcap")).returncode == 0
    r = _hil(capsys, "log", "recover", str(tmp_path / "cut.mcap"))
    assert r.returncode == 2 and "exists" in r.stderr
    r = _hil(
        capsys,
        "log",
        "recover",
        str(tmp_path / "cut.mcap"),
        "-o",
        str(tmp_path / "o.mcap"),
        "--json",
    )
    assert r.returncode == 0 and json.loads(r.stdout)["messages"]["/hil/cycle"] == 300


def test_a_forked_child_does_not_write_into_the_parents_ring(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, FAST)
    sink.put("/hil/cycle", cycle(0))
    pid = os.fork()
    if pid == 0:  # the child: its puts are refused, its exit must not end the parent's log
        ok = sink.put("/hil/cycle", cycle(99)) is False and not sink.close().complete
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert sink.put("/hil/cycle", cycle(1))
    assert sink.close().complete
    assert [r["seq"] for r in mcapio.read_records(sink.path, "/hil/cycle")] == [0, 1]


class Odd:
    """Picklable, but not JSON."""

    def __repr__(self) -> str:
        return "<odd>"


def test_odd_values_never_kill_the_writer(tmp_path: Path) -> None:
    with mcapio.open_sink(tmp_path, FAST) as sink:
        assert sink.put("/hil/cycle", {"seq": 1, "obj": Odd(), "b": b"\x01\x02"})
        assert sink.put("/hil/cycle", {"seq": 2, "big": 1 << 80})
        fn = lambda: 0  # noqa: E731
        assert sink.put("/hil/cycle", {"seq": 3, "fn": fn})  # encoded at put: kept as its repr
        circular: dict = {"seq": 4}
        circular["self"] = circular
        assert not sink.put("/hil/cycle", circular)  # no JSON at all: refused and counted
        assert not sink.put_many([("/hil/cycle", {"seq": 5}, None), ("/hil/cycle", circular, 1)])
    assert mcapio.read_records(sink.path, "/hil/cycle") == [
        {"seq": 1, "obj": "<odd>", "b": [1, 2]},
        {"seq": 2, "big": 1 << 80},
        {"seq": 3, "fn": repr(fn)},
    ]
    assert sink.dropped == 3  # the circular record, and both of the batch (all or none)


def test_frames_false_keeps_can_frames_out_of_the_log(tmp_path: Path) -> None:
    cfg = LoggingConfig(frames=False, flush_interval_s=0.1)
    with mcapio.open_sink(tmp_path, cfg) as sink:
        assert sink.put("/can/rx", sample_records()["/can/rx"][0])
        assert sink.put("/hil/cycle", cycle(0))
        assert sink.pid > 0 and sink.dropped == 0
    assert set(mcapio.LogReader(sink.path).by_topic()) == {"/hil/cycle"}


def test_sigterm_to_the_writer_finishes_the_file_after_a_grace_time(tmp_path: Path) -> None:
    path, fd = create_log_file(tmp_path, "term")
    sink = ProcessSink(path, fd, FAST, None, term_grace_s=0.2)
    for i in range(100):
        sink.put("/hil/cycle", cycle(i))
    os.kill(sink.pid, signal.SIGTERM)  # e.g. systemd stopping the whole service
    sink._proc.wait(timeout=120)
    assert mcapio.is_complete(path)
    result = sink.close()  # the writer left its summary on the socket
    assert result.complete and result.counts["/hil/cycle"] == 100
    close = mcapio.LogReader(path).metadata()["hil.log_close"]
    assert close["close_reason"] == "sigterm"


def test_put_wait_is_lossless_for_producers_that_may_wait(tmp_path: Path) -> None:
    cfg = LoggingConfig(queue_size=32, flush_interval_s=0.1)
    sink = mcapio.open_sink(tmp_path, cfg)
    os.kill(sink.pid, signal.SIGSTOP)
    done: list[bool] = []
    t = threading.Thread(
        target=lambda: done.extend(sink.put_wait("/hil/cycle", cycle(i)) for i in range(200))
    )
    try:
        t.start()
        deadline = time.monotonic() + 60
        while len(done) < 32:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        time.sleep(0.2)
        assert t.is_alive() and len(done) == 32  # waiting for space, nothing dropped
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    t.join(timeout=120)
    assert done == [True] * 200
    result = sink.close()
    assert result.complete
    seqs = [r["seq"] for r in mcapio.read_records(sink.path, "/hil/cycle")]
    assert seqs == list(range(200))
