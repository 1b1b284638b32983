"""A run whose sink discards every record (``hil sim --no-log``, a sweep point) builds none:
no /hil/cycle, /hil/stats or /plant/state record, and the same results as a run that logs
(the loop's traces and the true motor speed, bit for bit); a sink that keeps some records,
even one derived from NullSink, is still given all of them."""

from __future__ import annotations

import array

import pytest

from hil.config import DEFAULT_CONFIG, load_config
from hil.daemon import loop as loop_mod
from hil.daemon.inprocess_rig import run_sim
from hil.mcapio.sink import NullSink, Sink
from hil.mcapio.topics import CYCLE, PLANT_STATE, STATS
from plant_emulator.emulator import Emulator

DURATION_S = 1.2  # past one /hil/stats second


class Keep(Sink):
    """Every record, by topic, in memory."""

    def __init__(self) -> None:
        self.rec: dict[str, list[dict]] = {}

    def put(self, topic, record, log_time_ns=None):
        self.rec.setdefault(topic, []).append(record)
        return True

    dropped = 0

    def close(self):
        return None


class KeepCycles(NullSink):
    """A NullSink that keeps the /hil/cycle records (as a test's or a tool's sink does)."""

    def __init__(self) -> None:
        self.cycles: list[dict] = []

    def put(self, topic, record, log_time_ns=None):
        if topic == CYCLE:
            self.cycles.append(record)
        return True


def _bits(a) -> bytes:
    return array.array("d", a).tobytes()


def test_a_discarding_sink_builds_no_record_and_gets_the_results_of_a_logged_run(
    monkeypatch,
) -> None:
    cfg = load_config(DEFAULT_CONFIG)
    keep = Keep()
    logged = run_sim(cfg, keep, duration_s=DURATION_S)

    def refuse(*a, **k):
        raise AssertionError("a record was built for a sink that discards it")

    monkeypatch.setattr(loop_mod.ControlLoop, "_cycle_record", refuse)
    monkeypatch.setattr(loop_mod, "frame_record", refuse)
    monkeypatch.setattr(Emulator, "_state_record", refuse)
    monkeypatch.setattr(loop_mod.JitterStats, "window", refuse)  # the /hil/stats record's
    bare = run_sim(cfg, NullSink(), duration_s=DURATION_S)
    a, b = logged.result, bare.result
    assert b.state == a.state == "finished" and b.cycles == a.cycles == len(keep.rec[CYCLE])
    assert len(keep.rec[STATS]) >= 2  # the logged run did write its stats
    for name in ("t_s", "reference", "speed"):
        assert _bits(getattr(b, name)) == _bits(getattr(a, name)), name
    assert bytes(b.saturated) == bytes(a.saturated)
    # the true speed: the plant state records' motor speed, one per cycle, in order
    assert _bits(bare.true_speed) == _bits(r["motor_speed_rad_s"] for r in keep.rec[PLANT_STATE])
    assert _bits(bare.true_speed) == _bits(logged.true_speed)


def test_a_sink_derived_from_nullsink_that_keeps_records_gets_every_cycle() -> None:
    assert NullSink().logs_records is False
    sink = KeepCycles()
    assert sink.logs_records is True
    res = run_sim(load_config(DEFAULT_CONFIG), sink, duration_s=0.2).result
    assert [r["seq"] for r in sink.cycles] == list(range(res.cycles))


@pytest.mark.parametrize("method", ["put_many", "put_wait", "put_many_wait"])
def test_any_put_of_its_own_makes_a_nullsink_subclass_take_records(method) -> None:
    sub = type("Sub", (NullSink,), {method: lambda self, *a, **k: True})
    assert sub().logs_records is True
