"""A served `hil sim` (the wall-clock practice daemon, `--ctl-socket`) may run for days: it
keeps no per-cycle array. Found by the soak (scripts/soak.py): the daemon's resident memory
grew by 8 bytes a cycle (28.8 MB an hour at 1 kHz), the emulator's true motor speed kept for
step metrics that a served run never computes (the loop keeps no traces when served).

The run here is lockstep (the same run_sim path; the clock does not matter to the rule),
with a serve hook that does nothing: the cycle count comes from the loop's own result.
"""

from __future__ import annotations

import contextlib

from hil.config import DEFAULT_CONFIG, load_config
from hil.daemon.inprocess_rig import run_sim


def test_a_served_sim_keeps_no_per_cycle_true_speed() -> None:
    cfg = load_config(DEFAULT_CONFIG)
    served = run_sim(cfg, duration_s=0.2, serve=lambda loop: contextlib.nullcontext())
    assert served.result.cycles >= 150  # it ran
    assert len(served.true_speed) == 0 and len(served.result.t_s) == 0


def test_an_unserved_sim_keeps_one_true_speed_per_cycle() -> None:
    """The lockstep run's step metrics of the true speed still have their samples."""
    cfg = load_config(DEFAULT_CONFIG)
    sim = run_sim(cfg, duration_s=0.2)
    assert len(sim.true_speed) == sim.result.cycles == len(sim.result.t_s)
