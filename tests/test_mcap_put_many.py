"""Sink.put_many: one hand-off per cycle, all or none, on every sink; read back with the
``mcap`` package's reader and compared with the records that were put."""

from __future__ import annotations

import json
import math
import os
import signal
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil import mcapio
from hil.config import LoggingConfig
from hil.mcapio.topics import CAN_RX, CAN_TX, CYCLE, PLANT_STATE

FAST = LoggingConfig(flush_interval_s=0.05)


def items(n: int) -> list[tuple[str, dict, int | None]]:
    t = 1_000_000 * (n + 1)
    return [
        (CAN_TX, {"arbitration_id": 0x80, "dlc": 0, "data": [], "channel": None}, t),
        (CAN_RX, {"arbitration_id": 0x121, "dlc": 1, "data": [n % 256], "channel": "c"}, t),
        (PLANT_STATE, {"seq": n, "motor_speed_rad_s": 0.5 * n}, t),
        (CYCLE, {"seq": n, "speed_rad_s": 0.25 * n, "t_encoder_ns": None}, None),
    ]


def _no_nones(record: dict) -> dict:
    return {k: v for k, v in record.items() if v is not None}


def raw_messages(path: Path) -> list[tuple[str, int, dict]]:
    """(topic, log_time, decoded JSON) in file order, through the mcap package's reader."""
    with open(path, "rb") as f:
        return [
            (c.topic, m.log_time, json.loads(m.data))
            for _s, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]


@pytest.mark.parametrize("writer", ["process", "thread", "inline"])
def test_put_many_writes_every_record_in_order(tmp_path: Path, writer: str) -> None:
    with mcapio.open_sink(tmp_path, FAST, run_name="pm", writer=writer) as sink:
        for n in range(200):
            assert sink.put_many(items(n))
        assert sink.put_many([])  # nothing to hand off
    res = sink.close()
    assert res.whole and res.dropped == 0 and res.records_written == 800
    got = raw_messages(sink.path)
    # a None is written as an omitted field (hil.mcapio.schemas)
    want = [(tp, _no_nones(r)) for n in range(200) for tp, r, _t in items(n)]
    assert [(tp, r) for tp, _t, r in got] == want
    times = [t for _tp, t, _r in got]
    for k in range(200):  # given times kept; None: one "now" for the call, in epoch ns
        assert times[4 * k : 4 * k + 3] == [1_000_000 * (k + 1)] * 3
        assert times[4 * k + 3] > 1.7e18
    assert res.counts == {CAN_TX: 200, CAN_RX: 200, PLANT_STATE: 200, CYCLE: 200}


def test_put_many_nan_gets_the_flag_like_put(tmp_path: Path) -> None:
    rec = {"seq": 1, "speed_rad_s": math.nan, "x": [math.inf], "channel": None}
    with mcapio.open_sink(tmp_path, FAST) as sink:
        assert sink.put_many([(CYCLE, rec, 5)])
    ((_tp, _t, written),) = raw_messages(sink.path)
    assert "speed_rad_s" not in written and "channel" not in written
    assert written["x"] == [None]  # a list keeps its positions
    assert written["nonfinite"] == {"speed_rad_s": "nan", "x[0]": "inf"}


def _stopped(pid: int) -> bool:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "T"


def test_a_full_queue_refuses_the_whole_batch_and_counts_each_record(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, LoggingConfig(queue_size=18, flush_interval_s=0.05))
    os.kill(sink.pid, signal.SIGSTOP)  # nobody drains
    try:
        while not _stopped(sink.pid):
            pass
        accepted = 0
        while sink.put_many(items(accepted)):
            accepted += 1
        assert accepted == 4  # 16 records fit in 18; the 5th batch (4 more) does not
        assert sink.dropped == 4
        assert not sink.put_many(items(99)[:3]) and sink.dropped == 7
        assert sink.put(CYCLE, {"seq": 1000})  # one more record still fits (17 of 18)
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    res = sink.close()
    assert res.complete and res.dropped == 7 and not res.whole  # the run fails on it
    got = [r["seq"] for tp, _t, r in raw_messages(sink.path) if tp == CYCLE]
    assert got == [0, 1, 2, 3, 1000]  # whole batches only


def test_thread_sink_full_queue_is_all_or_none(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, LoggingConfig(queue_size=6), writer="thread")
    sink._stop.set()
    sink._thread.join()  # the writer thread has ended: nothing drains
    assert sink.put_many(items(0)) and not sink.put_many(items(1))
    assert sink.dropped == 4 and sink.queued == 4
    sink.close()


def test_no_frames_sink_and_null_sink(tmp_path: Path) -> None:
    with mcapio.open_sink(tmp_path, LoggingConfig(frames=False, flush_interval_s=0.05)) as sink:
        assert sink.put_many(items(0)) and sink.put_many_wait(items(1), 1.0)
    assert [tp for tp, _t, _r in raw_messages(sink.path)] == [PLANT_STATE, CYCLE] * 2
    null = mcapio.open_sink(tmp_path, LoggingConfig(enabled=False))
    assert null.put_many(items(0)) and null.put_many_wait(items(0)) and null.dropped == 0


def test_put_many_after_close_counts_late_drops(tmp_path: Path) -> None:
    sink = mcapio.open_sink(tmp_path, FAST)
    res = sink.close()
    assert not sink.put_many(items(0)) and sink.dropped == res.dropped + 4
