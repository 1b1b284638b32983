"""Tests for mutants of hil/daemon/cycle.py that tests/test_supervisor.py let survive.

Found by `make mutation` (docs/testing.md). Expected values are the rules' own statements
(docs/daemon.md and the module doc): what a cycle reports before any measurement, the text and
level of each event, one warning per run of missing measurements, the starting state's share
of ``max_missed_cycles``, the counters as counted here from the steps, an outside fault.
"""

from __future__ import annotations

from pathlib import Path

from drivers.encoder import to_counter
from hil.config import config_to_dict, load_config, parse_config
from hil.daemon.cycle import (
    CommandMode,
    Measurement,
    RigStatus,
    State,
    Supervisor,
)

ROOT = Path(__file__).resolve().parent.parent
STABLE = ROOT / "configs" / "ma_hori_stable.yaml"
OK = int(RigStatus.ENABLED | RigStatus.BOOTED)
FAULTED = OK | int(RigStatus.FAULT)


def _cfg(max_missed: int | None = None):
    d = config_to_dict(load_config(STABLE))
    if max_missed is not None:
        d["timing"]["max_missed_cycles"] = max_missed
    return parse_config(d, str(STABLE))


def _at(cfg, n: int, d: int = 0, status: int = OK) -> Measurement:
    return Measurement(to_counter(n * d, cfg.encoder.counter_bits), (n * 1000) % 65536, status)


def test_cycles_before_any_measurement_report_zeros_and_warn_once():
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    assert sup.fault_reason == "" and sup.state is State.INIT
    step = sup.step(0, None, skipped=0, setpoint=50.0)
    assert (step.count, step.count_unwrapped, step.rig_time_us, step.status) == (0, 0, 0, 0)
    assert step.speed_rad_s == 0.0 and step.drive_saturated is False
    assert step.encoder_missing is True and step.missed_in_a_row == 1
    assert step.command_raw == 0.0 and step.integrator_state == 0.0
    assert step.rate_limited is False
    assert step.events == [("warning", "measurement of cycle 0 missing: last one repeated")]
    step = sup.step(1, None, skipped=0, setpoint=50.0)
    assert step.events == [] and step.missed_in_a_row == 2  # one warning per run of missing
    step = sup.step(2, _at(cfg, 2), skipped=0, setpoint=50.0)
    assert step.events == [
        ("info", "state init -> ready: rig answers"),
        ("info", "state ready -> armed: armed by start"),
        ("info", "state armed -> running: rig enabled"),
    ]
    step = sup.step(3, None, skipped=0, setpoint=50.0)
    assert step.events == [("warning", "measurement of cycle 3 missing: last one repeated")]
    assert sup.fault_reason == "" and sup.counters.encoder_missing == 3


def test_starting_counts_missing_measurements_up_to_the_limit_not_beyond():
    limit = 4
    cfg = _cfg(max_missed=limit)
    sup = Supervisor.from_config(cfg, armed=True)
    for n in range(limit):
        assert sup.step(n, None, skipped=0, setpoint=50.0).state is State.INIT
    assert sup.step(limit, _at(cfg, limit), skipped=0, setpoint=50.0).state is State.RUNNING
    late = Supervisor.from_config(cfg, armed=True)
    for n in range(limit + 1):
        step = late.step(n, None, skipped=0, setpoint=50.0)
    assert step.state is State.FAULT
    assert step.events == [
        (
            "error",
            f"state init -> fault: {limit + 1} cycles in a row without ENCODER "
            f"(timing.max_missed_cycles = {limit})",
        )
    ]


def test_each_transition_has_its_event_text_and_level():
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    step = sup.step(0, _at(cfg, 0, status=FAULTED), skipped=0, setpoint=50.0)
    assert step.events == [
        ("info", "state init -> ready: rig answers"),
        ("info", "state ready -> armed: armed by start; rig fault latched: fault-reset edges"),
    ]
    step = sup.step(1, _at(cfg, 1), skipped=0, setpoint=50.0)
    assert step.events == [("info", "state armed -> running: rig fault cleared")]
    step = sup.step(2, _at(cfg, 2, status=FAULTED), skipped=0, setpoint=50.0)
    assert step.events == [("error", "state running -> fault: rig fault while running (fault bit)")]
    both = FAULTED | int(RigStatus.WATCHDOG_TRIPPED | RigStatus.SYNC_LOST)
    sup = Supervisor.from_config(cfg, armed=True)
    sup.step(0, _at(cfg, 0), skipped=0, setpoint=50.0)
    step = sup.step(1, _at(cfg, 1, status=both), skipped=0, setpoint=50.0)
    assert step.events == [
        ("error", "state running -> fault: rig fault while running (watchdog_tripped, sync_lost)")
    ]


def test_fault_from_outside_is_final_and_said_once():
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    for n in range(5):
        step = sup.step(n, _at(cfg, n), skipped=0, setpoint=50.0)
    assert step.state is State.RUNNING and step.integrator_state != 0.0
    assert sup.fault("lockstep lost") == [("error", "state running -> fault: lockstep lost")]
    assert sup.state is State.FAULT and sup.fault_reason == "lockstep lost"
    assert sup.fault("again") == [] and sup.fault_reason == "lockstep lost"
    step = sup.step(5, _at(cfg, 5), skipped=0, setpoint=50.0)
    assert step.state is State.FAULT and step.events == []
    assert step.command.mode == CommandMode.OFF and step.command.value == 0.0
    assert step.command_raw == 0.0 and step.integrator_state == 0.0
    assert step.rate_limited is False
    quiet = Supervisor.from_config(cfg, armed=True)
    assert quiet.fault("") == [("error", "state init -> fault")]  # no reason: no colon


def test_counters_count_running_and_saturated_cycles():
    cfg = _cfg()
    hi = cfg.limits.output_max
    sup = Supervisor.from_config(cfg, armed=True)
    # a standing rig at setpoint 0: no error, never saturated
    for n in range(20):
        step = sup.step(n, _at(cfg, n), skipped=0, setpoint=0.0)
        assert step.command.value == 0.0 and not step.command.saturated
    assert sup.counters.running_cycles == 20 and sup.counters.saturated_cycles == 0
    # a setpoint far out of reach: the first step's proportional part alone is kp x 1e6 >> hi
    big = Supervisor.from_config(cfg, armed=True)
    for n in range(15):
        step = big.step(n, _at(cfg, n), skipped=2 if n == 7 else 0, setpoint=1e6)
        assert step.command.value == hi and step.command.saturated
    assert big.counters.running_cycles == 15 and big.counters.saturated_cycles == 15
    assert big.counters.encoder_missing == 0
