"""The supervisor's states and faults (docs/daemon.md, "States" and "Faults"), without a bus.

Each test drives :class:`Supervisor` with measurements it makes itself (a rig moving a known
number of counts per cycle) and checks the rule as docs/daemon.md states it: which cycle a
transition happens on, the stop ramp against its closed form, mode 0 on the cycle a fault is
found, and that nothing re-enables by itself.
"""

from __future__ import annotations

import math

import pytest

from hil.daemon.cycle import CommandMode, Refused, State, Supervisor
from hil.daemon.guards import TripLimits, Trips
from tests.test_supervisor import OK, STABLE, Counts, _cfg

FAULTED = OK | 4


def _sup(armed=True, **over):
    cfg = _cfg(STABLE, **over)
    return cfg, Supervisor.from_config(cfg, armed=armed)


def _steps(sup, rig, n0, n1, sp=50.0, now=None, status=OK):
    """Steps n0..n1-1; returns [(state, command)] (copies)."""
    out = []
    for n in range(n0, n1):
        t = None if now is None else now(n)
        s = sup.step(n, rig.at(n, status), skipped=0, setpoint=sp, now_s=t)
        out.append((s.state, s.command))
    return out


def test_without_arming_the_drive_is_never_enabled_and_the_controller_never_steps():
    cfg, sup = _sup(armed=False)
    out = _steps(sup, Counts(cfg, d=3), 0, 200)
    assert {s for s, _ in out} == {State.READY}
    assert all(c.mode is CommandMode.OFF and not c.enable for _, c in out)
    assert sup.counters.running_cycles == 0


def test_arm_in_ready_runs_on_the_next_step_and_arm_in_init_waits_for_the_rig():
    cfg, sup = _sup(armed=False)
    rig = Counts(cfg, d=1)
    _steps(sup, rig, 0, 3)
    assert sup.arm("test") == "armed" and sup.state is State.ARMED
    state, cmd = _steps(sup, rig, 3, 4)[0]
    assert state is State.RUNNING and cmd.enable and sup.running_since == 3
    cfg, early = _sup(armed=False)
    assert early.arm("test").startswith("armed: runs once") and early.state is State.INIT
    assert early.step(0, None, skipped=0, setpoint=50.0).state is State.INIT
    assert early.step(1, rig.at(1), skipped=0, setpoint=50.0).state is State.RUNNING


@pytest.mark.parametrize("sp", [50.0, -37.5, 0.3])
def test_stop_ramps_the_setpoint_at_the_configured_rate_holds_then_mode_0(sp):
    rate, hold = 400.0, 0.01
    cfg, sup = _sup(operation__stop_ramp_rad_s2=rate, operation__stop_hold_s=hold)
    rig = Counts(cfg, d=0)
    _steps(sup, rig, 0, 20, sp=sp)
    sup.stop("test")
    assert sup.state is State.STOPPING
    used, n = [], 20
    while sup.state is State.STOPPING and n < 1000:
        s = sup.step(n, rig.at(n), skipped=0, setpoint=123.0)  # the given setpoint is ignored
        used.append((s.setpoint_rad_s, s.state, s.command))
        n += 1
    dv = rate * cfg.timing.period_s
    ramp = next(k for k in range(1, 10**6) if k * dv >= abs(sp))  # the cycle it reaches zero
    hold_n = round(hold / cfg.timing.period_s)
    # zero, closed loop, for hold_n cycles from that one; then the cycle of mode 0
    assert len(used) == ramp + hold_n
    assert [v for v, _, _ in used[ramp - 1 :]] == [0.0] * (hold_n + 1)
    for i, (v, _, _) in enumerate(used[:ramp]):  # the closed form of the ramp
        want = max(0.0, abs(sp) - (i + 1) * dv)
        assert abs(v) == pytest.approx(want, rel=1e-12, abs=1e-12) and (
            v == 0 or math.copysign(1, v) == math.copysign(1, sp)
        )
    assert all(c.enable for v, s, c in used[:-1])  # closed loop down to zero ...
    assert used[-1][1] is State.STOPPED and not used[-1][2].enable  # ... then mode 0
    assert _steps(sup, rig, n, n + 50)[-1] == (State.STOPPED, used[-1][2])  # and stays


def test_disarm_while_running_ramps_down_to_ready():
    cfg, sup = _sup()
    rig = Counts(cfg)
    _steps(sup, rig, 0, 5)
    sup.disarm("test")
    out = _steps(sup, rig, 5, 400)
    assert out[-1][0] is State.READY and not out[-1][1].enable


def test_estop_is_mode_0_at_the_next_step_and_only_reset_then_arm_enable_again():
    cfg, sup = _sup()
    rig = Counts(cfg, d=2)
    assert _steps(sup, rig, 0, 5)[-1][1].enable
    sup.estop("test")
    state, cmd = _steps(sup, rig, 5, 6)[0]
    assert state is State.FAULT and cmd.mode is CommandMode.OFF and not cmd.enable
    with pytest.raises(Refused):
        sup.arm("test")
    assert all(s is State.FAULT and not c.enable for s, c in _steps(sup, rig, 6, 100))
    sup.reset("test")
    assert _steps(sup, rig, 100, 101)[0][0] is State.READY  # not running by itself
    sup.arm("test")
    assert _steps(sup, rig, 101, 102)[0] == (State.RUNNING, sup.last_step.command)
    with pytest.raises(Refused):
        sup.reset("test")  # reset is for fault only


def test_a_silent_rig_heartbeat_faults_after_the_timeout_when_armed_not_when_ready():
    timeout = 0.05
    cfg, sup = _sup(operation__rig_heartbeat_timeout_s=timeout)
    rig = Counts(cfg)
    period = cfg.timing.period_s
    sup.rig_heartbeat(0.0, "ready", 7)
    out = _steps(sup, rig, 0, 100, now=lambda n: n * period)
    states = [s for s, _ in out]
    first = states.index(State.FAULT)
    # faults at the first cycle whose time exceeds the last heartbeat by more than the timeout
    assert first == math.floor(timeout / period) + 1
    assert "no rig HEARTBEAT" in sup.fault_reason
    cfg, idle = _sup(armed=False, operation__rig_heartbeat_timeout_s=timeout)
    idle.rig_heartbeat(0.0, "ready", 7)
    assert {s for s, _ in _steps(idle, rig, 0, 100, now=lambda n: n * period)} == {State.READY}


def test_ready_waits_for_a_rig_heartbeat_when_they_are_checked():
    cfg, sup = _sup(armed=False)
    rig = Counts(cfg)
    assert _steps(sup, rig, 0, 5, now=lambda n: n * 1e-3)[-1][0] is State.INIT
    sup.rig_heartbeat(0.005, "ready", 1)
    assert _steps(sup, rig, 5, 6, now=lambda n: n * 1e-3)[0][0] is State.READY


@pytest.mark.parametrize(
    "report, cause",
    [
        (lambda s: s.rig_heartbeat(0.0, "fault", 1), "state fault"),
        (lambda s: s.rig_heartbeat(0.0, "ready", 2), "rebooted"),
        (lambda s: s.rig_heartbeat(0.0, "boot_up", 1), "rebooted"),
        (lambda s: s.rig_emcy("command_timeout"), "EMCY command_timeout"),
    ],
)
def test_rig_reports_fault_a_running_supervisor_but_not_an_idle_one(report, cause):
    for armed in (True, False):
        cfg, sup = _sup(armed=armed)
        rig = Counts(cfg)
        sup.rig_heartbeat(0.0, "ready", 1)
        _steps(sup, rig, 0, 5)
        report(sup)
        state, cmd = _steps(sup, rig, 5, 6)[0]
        if armed:
            assert state is State.FAULT and cause in sup.fault_reason and not cmd.enable
        else:
            assert state is State.READY
    cfg, sup = _sup()
    _steps(sup, Counts(cfg), 0, 5)
    sup.rig_emcy("no_error")
    assert sup.state is State.RUNNING


def test_a_rig_fault_bit_while_running_faults_that_cycle():
    cfg, sup = _sup()
    rig = Counts(cfg)
    _steps(sup, rig, 0, 5)
    state, cmd = _steps(sup, rig, 5, 6, status=FAULTED)[0]
    assert state is State.FAULT and not cmd.enable and "rig fault" in sup.fault_reason


def test_the_speed_trip_faults_on_the_first_cycle_beyond_it_with_mode_0():
    cfg, sup = _sup(limits__speed_trip_rad_s=100.0)
    fast = Counts(cfg, d=1)  # the closed-form speed of d counts per cycle
    per_count = fast.speed(cfg)
    d_trip = math.floor(100.0 / per_count) + 1
    ok = Counts(cfg, d=d_trip - 1)
    assert {s for s, _ in _steps(sup, ok, 0, 10)} == {State.RUNNING}
    cfg, sup = _sup(limits__speed_trip_rad_s=100.0)
    out = _steps(sup, Counts(cfg, d=d_trip), 0, 10)
    assert out[1][0] is State.FAULT and not out[1][1].enable  # cycle 0 has no speed yet
    assert "speed_trip_rad_s" in sup.fault_reason


def test_the_following_error_faults_after_its_time_not_before():
    t_fe = 0.02
    cfg, sup = _sup(limits__following_error_rad_s=10.0, limits__following_error_s=t_fe)
    out = _steps(sup, Counts(cfg, d=0), 0, 100, sp=50.0)  # the rig does not move: error 50
    first = [s for s, _ in out].index(State.FAULT)
    assert first == round(t_fe / cfg.timing.period_s)  # the (k+1)-th cycle, from cycle 0
    assert "following error" in sup.fault_reason


def test_a_command_saturated_longer_than_stall_s_faults():
    cfg, sup = _sup(limits__stall_s=0.03)
    out = _steps(sup, Counts(cfg, d=0), 0, 200, sp=5000.0)  # far beyond: saturated at once
    first = [s for s, _ in out].index(State.FAULT)
    assert first == round(0.03 / cfg.timing.period_s)
    assert "stall" in sup.fault_reason and not out[first][1].enable


def test_the_controllers_fault_flag_is_a_fault():
    cfg, sup = _sup()
    rig = Counts(cfg)
    _steps(sup, rig, 0, 3)
    state, cmd = _steps(sup, rig, 3, 4, sp=math.nan)[0]
    assert state is State.FAULT and not cmd.enable
    assert "controller" in sup.fault_reason


def test_trips_on_their_own_non_finite_speed_and_no_limits():
    trips = Trips(TripLimits(), 1e-3)
    assert trips.measured(math.nan, 0.0, 1).startswith("non-finite")
    assert trips.measured(math.inf, 0.0, 1).startswith("non-finite")
    assert trips.measured(1e9, -1e9, 1) is None  # every limit off
    assert trips.commanded(True, False, 10**6) is None
    assert trips.heartbeat(100.0, 0.0) is None


def test_a_dry_run_decides_every_command_but_sends_mode_0():
    """`--dry-run`: armed and running, the cycle record logs the command it would send
    (flags bit 3 set), the COMMAND frames on the bus are all mode 0, the rig never enabled."""
    from drivers.protocol import COMMAND, Protocol
    from hil.daemon.inprocess_rig import run_sim
    from hil.mcapio.sink import Sink
    from hil.mcapio.topics import CAN_TX, CYCLE

    class Keep(Sink):
        logs_frames = True

        def __init__(self):
            self.rec = {CYCLE: [], CAN_TX: []}

        def put(self, topic, record, log_time_ns=None):
            if topic in self.rec:
                self.rec[topic].append(record)
            return True

        dropped = 0

        def close(self):
            return None

    cfg = _cfg(STABLE)
    sink = Keep()
    sim = run_sim(cfg, sink, duration_s=0.2, dry_run=True)
    assert sim.result.state == "finished" and sim.result.running_cycles == 200
    cycles = sink.rec[CYCLE]
    assert all(r["state"] == "running" and r["command_mode"] == 1 for r in cycles)
    assert all(r["flags"] & 8 for r in cycles) and any(r["command_applied"] != 0 for r in cycles)
    proto = Protocol()
    codec = proto.codecs[COMMAND]
    sent = [
        codec.decode(bytes(f["data"]))
        for f in sink.rec[CAN_TX]
        if f["arbitration_id"] == codec.frame_id
    ]
    assert len(sent) >= 200 and all(v["mode"] == 0 and v["enable"] == 0 for v in sent)
    assert max(abs(s) for s in sim.true_speed) == 0.0  # the plant never moved
