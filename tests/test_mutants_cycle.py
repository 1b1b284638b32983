"""Tests for mutants of hil/daemon/cycle.py that tests/test_supervisor.py let survive.

Found by `make mutation` (docs/testing.md). Expected values are the rules' own statements
(docs/daemon.md and the module doc): what a cycle reports before any measurement, the text and
level of each event, one warning per run of missing measurements, the starting state's share
of ``max_missed_cycles``, the counters as counted here from the steps, an outside fault.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.encoder import to_counter
from hil.config import config_to_dict, load_config, parse_config
from hil.daemon.cycle import (
    OFF,
    Command,
    CommandMode,
    CycleStep,
    Measurement,
    Refused,
    RigStatus,
    State,
    StopProfile,
    Supervisor,
)
from hil.daemon.guards import TripLimits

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


# ---- the operator's acts, the rig's reports, the stop ramp and the trips (2026-12-25) ----
# Survivors of the 2026-12-25 run (cycle.py of 672 mutants). Expected values: the rules of the
# module doc and docs/daemon.md ("States", "Faults") written out here, the texts as the daemon
# logs them, and the closed forms of the stop ramp and of the trip timers.


def _states_cfg(**over):
    from tests.test_supervisor import STABLE as path
    from tests.test_supervisor import _cfg as cfg_with

    return cfg_with(path, **over)


def _bare(cfg, **kw) -> Supervisor:
    """A supervisor built without from_config (its own defaults for trips and stop)."""
    from hil.daemon.controller_builder import build_controller

    return Supervisor(
        build_controller(cfg),
        period_s=cfg.timing.period_s,
        encoder=cfg.encoder,
        command_mode=CommandMode.TORQUE,
        max_missed_cycles=cfg.timing.max_missed_cycles,
        output_limits=(-1.0, 1.0),
        **kw,
    )


@pytest.mark.parametrize("cause", ["missing", "outside", "estop"])
def test_a_fault_cancels_an_arm_that_was_waiting_for_the_rig(cause):
    """docs/daemon.md: fault is left only by reset, to init, and nothing re-enables by itself:
    after the reset the rig must be ready again *and armed again*. An arm given in init (the
    start's, `hil run --arm`) that a fault interrupted must not enable the drive after the
    reset (it did: the arm stayed pending through the fault)."""
    cfg = _cfg(max_missed=2)
    sup = Supervisor.from_config(cfg, armed=True)
    if cause == "missing":
        for n in range(3):
            sup.step(n, None, skipped=0, setpoint=50.0)
    elif cause == "outside":
        sup.fault("lockstep lost")
    else:
        sup.estop("test")
    assert sup.state is State.FAULT
    sup.reset("test")
    for n in range(3, 30):
        step = sup.step(n, _at(cfg, n), skipped=0, setpoint=50.0)
        assert step.state is State.READY and not step.command.enable
    assert sup.arm("test") == "armed"
    assert sup.step(30, _at(cfg, 30), skipped=0, setpoint=50.0).state is State.RUNNING


def test_the_status_before_any_cycle_is_at_rest_and_the_defaults_are_the_documented_ones():
    """`hil ctl status` reads last_step before the first cycle: mode 0, zeros, init."""
    cfg = _cfg()
    sup = _bare(cfg)
    rest = CycleStep(OFF, State.INIT, 0, 0, 0, 0, 0.0, False)
    assert sup.last_step == rest and sup.last_step.command == Command(0.0, CommandMode.OFF)
    assert sup.running_since is None
    # no trips given: every trip off; no stop profile: StopProfile's 500 rad/s^2 and 50 ms
    assert sup.trips.limits == TripLimits() and sup.trips.period_s == cfg.timing.period_s
    assert sup.stop_profile == StopProfile(500.0, 0.05)
    # a stop begun before any cycle: no ramp (setpoint 0), the hold, a margin of 10
    assert sup.stop_cycles_bound() == round(0.05 / cfg.timing.period_s) + 10
    trips, stop = TripLimits(speed_trip_rad_s=9.0, stall_s=0.2), StopProfile(40.0, 0.0)
    given = _bare(cfg, trips=trips, stop=stop)
    assert given.trips.limits is trips and given.stop_profile is stop


def test_from_config_is_not_armed_by_default_and_keeps_the_configs_trips_and_stop():
    cfg = _states_cfg(
        limits__speed_trip_rad_s=321.0,
        limits__stall_s=0.25,
        operation__stop_ramp_rad_s2=123.0,
        operation__stop_hold_s=0.007,
        operation__rig_heartbeat_timeout_s=None,
    )
    sup = Supervisor.from_config(cfg)
    assert sup.trips.limits == TripLimits.from_config(cfg)
    assert sup.trips.limits.speed_trip_rad_s == 321.0 and sup.trips.limits.stall_s == 0.25
    assert sup.stop_profile == StopProfile(123.0, 0.007)
    for n in range(20):
        step = sup.step(n, _at(cfg, n), skipped=0, setpoint=50.0)
        assert step.state is State.READY and not step.command.enable


def _running(cfg, n: int = 5, sp: float = 50.0) -> Supervisor:
    sup = Supervisor.from_config(cfg, armed=True)
    for i in range(n):
        assert sup.step(i, _at(cfg, i), skipped=0, setpoint=sp).state is State.RUNNING
    return sup


def test_each_act_returns_and_logs_what_it_did_in_each_state():
    cfg = _cfg()
    sup = Supervisor.from_config(cfg)  # init, not armed
    assert sup.arm() == "armed: runs once the rig is ready" and sup.take_events() == []
    assert sup.disarm() == "disarmed (init)" and sup.state is State.INIT  # the arm cancelled
    step = sup.step(0, _at(cfg, 0), skipped=0, setpoint=50.0)
    assert step.state is State.READY and step.events == [
        ("info", "state init -> ready: rig answers")
    ]
    assert sup.arm() == "armed"  # the default who: "operator"
    assert sup.take_events() == [("info", "state ready -> armed: armed by operator")]
    assert sup.take_events() == []  # taken once
    assert sup.arm() == "already armed"
    assert sup.disarm() == "disarmed (ready)"
    assert sup.stop() == "stopping (stopped)"
    assert sup.stop() == "nothing to stop in state stopped"
    assert sup.disarm() == "disarmed (ready)"
    assert sup.take_events() == [
        ("info", "state armed -> ready: disarmed by operator"),
        ("info", "state ready -> stopped: stop by operator"),
        ("info", "state stopped -> ready: disarmed by operator"),
    ]
    sup.arm("desk")
    sup.stop("desk")  # armed -> stopped; the events reach the next step's
    step = sup.step(1, _at(cfg, 1), skipped=0, setpoint=50.0)
    assert step.state is State.STOPPED and step.events == [
        ("info", "state ready -> armed: armed by desk"),
        ("info", "state armed -> stopped: stop by desk"),
    ]
    assert sup.arm("desk") == "armed" and sup.state is State.ARMED  # stopped -> armed
    assert sup.step(2, _at(cfg, 2), skipped=0, setpoint=50.0).state is State.RUNNING
    assert sup.arm() == "already running"
    assert sup.stop() == "stopping (stopping)"
    assert sup.arm() == "already stopping"
    assert sup.take_events() == [
        ("info", "state running -> stopping: stop by operator: setpoint ramps to 0")
    ]
    assert sup.estop() == "fault (emergency stop)"
    assert sup.take_events() == [("error", "state stopping -> fault: emergency stop by operator")]
    assert sup.fault_reason == "emergency stop by operator"
    with pytest.raises(Refused) as err:
        sup.arm()
    assert str(err.value) == "cannot arm in state fault: emergency stop by operator (reset first)"
    with pytest.raises(Refused) as err:
        sup.disarm()
    assert (
        str(err.value) == "cannot disarm in state fault: emergency stop by operator (reset first)"
    )
    assert sup.stop() == "nothing to stop in state fault"
    assert sup.reset() == "init" and sup.fault_reason == ""
    assert sup.take_events() == [
        ("info", "state fault -> init: reset by operator (was: emergency stop by operator)")
    ]
    with pytest.raises(Refused) as err:
        sup.reset()
    assert str(err.value) == "reset is for state fault; the state is init"


def test_disarm_while_running_ramps_down_then_ready_and_stop_while_stopping_restarts_nothing():
    cfg = _states_cfg(operation__stop_ramp_rad_s2=1000.0, operation__stop_hold_s=0.002)
    sup = _running(cfg, sp=2.0)  # 1 rad/s per cycle at T = 1 ms: 2 ramp cycles, hold 2
    assert sup.disarm() == "disarmed (stopping)"
    events = [
        e for n in range(5, 12) for e in sup.step(n, _at(cfg, n), skipped=0, setpoint=9.0).events
    ]
    assert sup.state is State.READY and events == [
        ("info", "state running -> stopping: stop by operator: setpoint ramps to 0"),
        ("info", "state stopping -> ready: setpoint ramp done: mode 0"),
    ]


def test_reset_counts_missing_measurements_and_waits_for_a_heartbeat_afresh():
    limit, period = 3, 1e-3
    cfg = _states_cfg(timing__max_missed_cycles=limit, operation__rig_heartbeat_timeout_s=0.5)
    sup = Supervisor.from_config(cfg)
    sup.rig_heartbeat(0.0, "operational", 1)
    for n in range(limit + 1):
        sup.step(n, None, skipped=0, setpoint=0.0, now_s=n * period)
    assert sup.state is State.FAULT
    sup.reset()
    n0 = limit + 1
    for n in range(n0, n0 + limit):  # the limit's missing cycles again, from zero
        step = sup.step(n, None, skipped=0, setpoint=0.0, now_s=n * period)
        assert step.state is State.INIT and step.missed_in_a_row == n - n0 + 1
    # a measurement, but the heartbeat heard before the reset does not count: still init
    n = n0 + limit
    assert sup.step(n, _at(cfg, n), skipped=0, setpoint=0.0, now_s=n * period).state is State.INIT
    sup.rig_heartbeat((n + 1) * period, "operational", 1)
    step = sup.step(n + 1, _at(cfg, n + 1), skipped=0, setpoint=0.0, now_s=(n + 1) * period)
    assert step.state is State.READY
    assert step.events == [("info", "state init -> ready: rig answers and its HEARTBEAT is heard")]


def test_rig_reports_fault_with_their_texts_while_active_and_nothing_otherwise():
    cfg = _cfg()
    cases = [
        (lambda s: s.rig_heartbeat(1.0, "operational", 8), "rig rebooted (boot counter 8)"),
        (lambda s: s.rig_heartbeat(1.0, "boot_up", 7), "rig rebooted (boot counter 7)"),
        (lambda s: s.rig_heartbeat(1.0, "fault", 7), "rig HEARTBEAT in state fault"),
        (lambda s: s.rig_emcy("overcurrent"), "rig EMCY overcurrent"),
        (lambda s: s.foreign_sync("17"), "another master's SYNC on the bus (seq 17)"),
    ]
    for report, why in cases:
        sup = _running(cfg)
        sup.rig_heartbeat(0.5, "operational", 7)  # the first heartbeat heard: no reboot
        sup.rig_emcy("no_error")
        assert sup.state is State.RUNNING and sup.take_events() == []
        report(sup)
        assert sup.fault_reason == why
        assert sup.take_events() == [("error", f"state running -> fault: {why}")]
        idle = Supervisor.from_config(cfg)
        idle.step(0, _at(cfg, 0), skipped=0, setpoint=0.0)
        idle.rig_heartbeat(0.5, "operational", 7)
        report(idle)
        assert idle.state is State.READY and idle.take_events() == []
    # armed: a heartbeat in state fault is the latch being cleared, no new fault
    armed = Supervisor.from_config(cfg, armed=True)
    armed.step(0, _at(cfg, 0, status=FAULTED), skipped=0, setpoint=0.0)
    armed.rig_heartbeat(0.5, "fault", 7)
    assert armed.state is State.ARMED


def test_an_armed_supervisor_sends_reset_edges_only_for_a_rig_fault():
    """Armed with a healthy rig whose measurements then go missing: plain mode 0, no
    fault-reset level (the edges are for a latched fault: docs/daemon.md, "States");
    unarmed, a faulted rig gets no edges either."""
    cfg = _cfg(max_missed=50)
    sup = Supervisor.from_config(cfg)
    sup.step(0, _at(cfg, 0), skipped=0, setpoint=50.0)
    sup.arm()
    for n in range(1, 8):
        step = sup.step(n, None, skipped=0, setpoint=50.0)
        assert step.state is State.ARMED and step.command == OFF
    idle = Supervisor.from_config(cfg)
    for n in range(12):
        step = idle.step(n, _at(cfg, n, status=FAULTED), skipped=0, setpoint=50.0)
        assert step.state is State.READY and step.command == OFF


def test_retune_takes_the_new_limits_trips_and_stop_profile():
    cfg = _cfg()
    sup = _running(cfg)
    new = _states_cfg(
        limits__output_max=2.5,
        limits__output_min=-1.5,
        limits__speed_trip_rad_s=77.0,
        limits__following_error_rad_s=5.0,
        operation__stop_ramp_rad_s2=250.0,
        operation__stop_hold_s=0.02,
    )
    sup.retune(new)
    assert (sup.lower, sup.upper) == (-1.5, 2.5)
    assert sup.trips.limits == TripLimits.from_config(new)
    assert sup.trips.period_s == cfg.timing.period_s
    assert sup.stop_profile == StopProfile(250.0, 0.02)


def test_stop_cycles_bound_is_the_ramp_the_hold_and_ten():
    rate, hold, sp = 400.0, 0.013, 50.3
    cfg = _states_cfg(operation__stop_ramp_rad_s2=rate, operation__stop_hold_s=hold)
    sup = _running(cfg, sp=sp)
    period = cfg.timing.period_s
    assert sup.stop_cycles_bound() == math.ceil(sp / (rate * period)) + round(hold / period) + 10


def _ramp_model(sp0: float, dv: float, hold: int, skips: list[int]) -> list[tuple[float, bool]]:
    """(setpoint, stopped after this step) per step: the ramp at k deadlines since the stop is
    sp0 - k dv (skipped deadlines count: the rate is in time); at zero, the step that finds
    ``hold`` deadlines already served at zero ends the stop."""
    out, k, at_zero = [], 0, None
    for s in skips:
        k += 1 + s
        left = abs(sp0) - k * dv
        if left > 0:
            out.append((math.copysign(left, sp0), False))
            continue
        at_zero = 0 if at_zero is None else at_zero
        out.append((0.0, at_zero >= hold))
        at_zero += 1 + s
        if out[-1][1]:
            break
    return out


@pytest.mark.parametrize(
    "sp0,hold_s,skips",
    [
        (-3.0, 0.01, [0, 2, 0, 3, 0, 0, 4, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
        (0.5, 0.004, [0, 0, 0, 1, 2, 0, 0, 0]),  # reaches exactly zero at 2 deadlines
        (1.0, 0.0, [0] * 10),  # no hold: mode 0 on the first step at zero
    ],
)
def test_the_stop_ramp_and_its_hold_count_skipped_deadlines(sp0, hold_s, skips):
    rate = 250.0  # 0.25 rad/s per 1 ms deadline: exact in binary
    cfg = _states_cfg(operation__stop_ramp_rad_s2=rate, operation__stop_hold_s=hold_s)
    sup = _running(cfg, sp=sp0)
    period = cfg.timing.period_s
    sup.stop()
    want = _ramp_model(sp0, rate * period, round(hold_s / period), skips)
    assert want[-1][1]  # the model's stop ends within the steps given
    n = 5
    for (sp, done), s in zip(want, skips, strict=False):
        n += 1 + s
        step = sup.step(n, _at(cfg, n), skipped=s, setpoint=99.0)
        assert step.setpoint_rad_s == pytest.approx(sp, abs=1e-12)
        assert (step.state is State.STOPPED) == done, (n, sp)
        if sp == 0.0:
            assert math.copysign(1.0, step.setpoint_rad_s) == 1.0  # +0.0, not -0.0


@pytest.mark.parametrize("trip", ["following_error", "stall"])
def test_the_trip_timers_count_skipped_deadlines(trip):
    """A limit of k deadlines trips on the step that brings the deadlines beyond k (each
    step counts itself and the deadlines skipped before it)."""
    limit_s = 0.02
    if trip == "following_error":
        over = {"limits__following_error_rad_s": 10.0, "limits__following_error_s": limit_s}
    else:
        over = {"limits__stall_s": limit_s}
    cfg = _states_cfg(**over)
    sup = Supervisor.from_config(cfg, armed=True)
    k = round(limit_s / cfg.timing.period_s)
    skips = [0, 4, 4, 4, 4, 4, 4]
    deadlines, n = 0, 0
    for s in skips:
        n += 1 + s
        deadlines += 1 + s
        step = sup.step(n, _at(cfg, n), skipped=s, setpoint=5000.0)  # standing rig, far off
        assert (step.state is State.FAULT) == (deadlines > k), deadlines
        if step.state is State.FAULT:
            break
    assert step.state is State.FAULT
    assert (trip.replace("_", " ") if trip != "stall" else "(stall)") in sup.fault_reason
