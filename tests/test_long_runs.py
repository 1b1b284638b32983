"""A daemon that runs for days keeps bounded memory (issue: "Long runs").

The timing statistics keep the last ``keep`` samples and a 1 us histogram; its percentiles
are compared with numpy's exact ones over the same samples (agree to one bin, 1 us). The
loop without traces (a daemon with a control socket) is run for many cycles and the memory
it allocates is measured with tracemalloc: it must not grow with the cycles.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from hil.config import load_config
from hil.daemon.inprocess_rig import InProcessRig
from hil.daemon.loop import ControlLoop
from hil.daemon.result import MAX_EVENTS_KEPT, LoopResult
from hil.daemon.timing import HIST_BIN_US, JitterStats, SimulatedClock
from tests.test_supervisor import STABLE


def test_bounded_jitter_keeps_keep_samples_and_histogram_percentiles_match_numpy():
    rng = np.random.default_rng(1)
    lat = rng.gamma(2.0, 20.0, 50_000)
    cyc = rng.gamma(3.0, 15.0, 50_000) + 5.0
    bounded, full = JitterStats(keep=1000), JitterStats()
    for i, (a, b) in enumerate(zip(lat, cyc, strict=True)):
        bounded.add(float(a), float(b))
        full.add(float(a), float(b))
        if i % 1000 == 999:
            bounded.window()
            full.window()
            assert len(bounded.cycle_us) <= 2 * 1000
    (bl, bc), (fl, fc) = bounded.since_start(), full.since_start()
    for got, want in ((bl, fl), (bc, fc)):
        assert got[2] == want[2]  # the max is exact
        for g, w in zip(got[:2], want[:2], strict=True):
            assert abs(g - w) <= HIST_BIN_US  # median and p99 to one bin
    s = bounded.summary()
    assert s["cycle_us"]["max"] == pytest.approx(float(cyc.max()))


def test_events_are_bounded():
    res = LoopResult()
    for i in range(MAX_EVENTS_KEPT + 5):
        res.events.append(("info", str(i)))
    assert len(res.events) == MAX_EVENTS_KEPT and res.events[-1] == (
        "info",
        str(MAX_EVENTS_KEPT + 4),
    )


def _loop_allocated_bytes(cycles: int) -> int:
    cfg = load_config(STABLE)
    clock = SimulatedClock()
    rig = InProcessRig(cfg, clock)
    loop = ControlLoop(
        cfg,
        rig,
        clock,
        duration_s=cycles * cfg.timing.period_s,
        answers_synchronously=True,
        armed=True,
        ramp_at_end=False,
        keep_traces=False,
    )
    tracemalloc.start()
    try:
        loop.run()
        current, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        rig.shutdown()
    return current


def test_a_run_without_traces_does_not_grow_with_its_cycles():
    """45 000 cycles hold no more than 25 000 do, to within 64 kB: the kept timing samples
    (10 s, trimmed back to 10 000 once 20 000 are held) are at the same point of their
    sawtooth, and the histograms are fixed; the traced loop would grow by ~40 B/cycle,
    800 kB over the 20 000 extra cycles."""
    short = _loop_allocated_bytes(25_000)
    long = _loop_allocated_bytes(45_000)
    assert long - short < 64 * 1024, (short, long)
