"""hil/daemon/cycle.py: the supervisor on its own, as the emulator's handle/poll are tested.

No bus, no clock, no sink: each test feeds :class:`Supervisor.step` measurements it makes
itself and checks the commands against something the supervisor did not compute: a second
:class:`~hil.control.base.Controller` built from the same config and stepped here with the
rule's inputs, a closed form, or the rule's own statement (docs/daemon.md, the module doc).
The replay tests feed it what a whole ``run_sim`` logged and ask for the same commands bit
for bit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from drivers.encoder import RIG_TIME_WRAP_US, to_counter
from hil.config import config_to_dict, load_config, parse_config
from hil.daemon.controller_builder import build_controller
from hil.daemon.cycle import (
    RESET_ATTEMPTS,
    CommandMode,
    Measurement,
    RigStatus,
    State,
    Supervisor,
)
from hil.daemon.inprocess_rig import run_sim
from hil.mcapio.topics import CYCLE

ROOT = Path(__file__).resolve().parent.parent
STABLE = ROOT / "configs" / "ma_hori_stable.yaml"
DULF = ROOT / "configs" / "dulf_dc_motor.yaml"
#: a healthy rig's status: enabled, booted, nothing else
OK = int(RigStatus.ENABLED | RigStatus.BOOTED)
FAULTED = OK | int(RigStatus.FAULT)
ENCODER_ID = 0x121  # ENCODER's arbitration id (node 1); data[6] is its seq low byte


def _cfg(path: Path = STABLE, **over):
    """The config at ``path`` with ``section__key=value`` overrides."""
    d = config_to_dict(load_config(path))
    for key, value in over.items():
        node = d
        *parents, leaf = key.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return parse_config(d, str(path))


class Counts:
    """A rig moving ``d`` counts per cycle, its clock 1000 us per cycle, both wrapping."""

    def __init__(self, cfg, d: int = 0, c0: int = 0, t0_us: int = 0):
        self.d, self.c0, self.t0 = d, c0, t0_us
        self.bits = cfg.encoder.counter_bits

    def at(self, n: int, status: int = OK) -> Measurement:
        count = to_counter(self.c0 + n * self.d, self.bits)
        return Measurement(count, (self.t0 + n * 1000) % RIG_TIME_WRAP_US, status)

    def speed(self, cfg) -> float:
        """The closed form: counts per cycle x motor_rad_per_count / T."""
        return self.d * cfg.encoder.motor_rad_per_count / cfg.timing.period_s


def close(a: float, b: float) -> bool:
    return a == pytest.approx(b, rel=1e-9, abs=1e-12)


def snap(step):
    """A copy of a CycleStep: the supervisor reuses one object for every step."""
    return dataclasses.replace(step, events=list(step.events))


def _run_to_running(sup: Supervisor, cfg, rig: Counts, n_cycles: int, sp: float, ref=None):
    """Cycles 0..n_cycles-1 with good measurements; ``ref`` (a Controller) is stepped alike
    from cycle 0 on with the closed-form speed (0 at the first sample: no difference yet)."""
    steps = []
    for n in range(n_cycles):
        steps.append(snap(sup.step(n, rig.at(n), skipped=0, setpoint=sp)))
        if ref is not None:
            ref.step(sp, 0.0 if n == 0 else rig.speed(cfg))
    return steps


# ---- a run's measurements, replayed ------------------------------------------------------


class KeepCycles:
    """A sink that keeps the /hil/cycle records in memory (no file, no writer process)."""

    logs_frames = False
    dropped = 0

    def __init__(self):
        self.cycles: list[dict] = []

    def put(self, topic, record, log_time_ns=None):
        if topic == CYCLE:
            self.cycles.append(dict(record))
        return True

    def put_wait(self, topic, record, log_time_ns=None, timeout_s=None):
        return self.put(topic, record, log_time_ns)

    def close(self):
        return None


def _drop_encoders(seqs):
    """``tamper`` for run_sim: the rig's ENCODERs of these seq low bytes are lost."""

    def tamper(msg):
        if msg.arbitration_id == ENCODER_ID and msg.data[6] in seqs:
            return None
        return msg

    return tamper


def _trip_at(seq: int, bits: int):
    """``tamper``: ENCODER(seq) reports extra status bits (RigStatus order from bit 56)."""
    import can

    def tamper(msg):
        if msg.arbitration_id == ENCODER_ID and msg.data[6] == seq:
            data = bytearray(msg.data)
            data[7] |= bits
            return can.Message(arbitration_id=ENCODER_ID, is_extended_id=False, data=bytes(data))
        return msg

    return tamper


REPLAYS = {
    "stable": (STABLE, {}, 0.8, None, "finished"),
    "dulf": (DULF, {}, 0.8, None, "finished"),
    # the loop must hand the supervisor the offset setpoint, not the reference
    "stable-offset": (STABLE, {"setpoint__offset_pct": 3.0}, 0.5, None, "finished"),
    # lost ENCODERs (None path), within the limit, then too many in a row: FAULT
    "stable-lost": (
        STABLE,
        {"timing__max_missed_cycles": 4},
        0.5,
        _drop_encoders({30, 31, 77, 78, 79, 80} | set(range(200, 206))),
        "fault",
    ),
    # a 12-bit counter wraps every 2048 counts (about 32 ms at 50 rad/s): the raw count logged
    "stable-12bit": (STABLE, {"encoder__counter_bits": 12}, 0.5, None, "finished"),
    "dulf-lost": (DULF, {}, 0.5, _drop_encoders({10, 11, 12, 100, 150, 151}), "finished"),
    # a rig fault (watchdog_tripped + fault) while running
    "stable-rig-fault": (STABLE, {}, 0.5, _trip_at(150, 0b110), "fault"),
}


@pytest.mark.parametrize("name", list(REPLAYS))
def test_a_runs_measurements_replayed_give_the_same_commands_bit_for_bit(name):
    path, over, duration, tamper, end = REPLAYS[name]
    cfg = _cfg(path, **over)
    keep = KeepCycles()
    res = run_sim(cfg, keep, duration_s=duration, tamper=tamper).result
    assert res.state == end, res.reason
    cycles = keep.cycles
    assert len(cycles) == res.cycles > 100
    sup = Supervisor.from_config(cfg, armed=True)
    missing = 0
    for rec in cycles:
        m = None
        if not rec["encoder_missing"]:
            m = Measurement(rec["count"], rec["rig_time_us"], rec["encoder_status"])
        missing += m is None
        step = sup.step(
            rec["seq"], m, skipped=rec["skipped_cycles"], setpoint=rec["setpoint_rad_s"]
        )
        cmd = step.command
        flags = int(cmd.enable) | int(cmd.fault_reset) << 1 | int(cmd.saturated) << 2
        got = (cmd.value.hex(), int(cmd.mode), flags, str(step.state))
        want = (
            float(rec["command_applied"]).hex(),
            rec["command_mode"],
            rec["flags"],
            rec["state"],
        )
        assert got == want, f"cycle {rec['seq']}"
        assert step.speed_rad_s.hex() == float(rec["speed_rad_s"]).hex(), rec["seq"]
        assert step.command_raw.hex() == float(rec["command_raw"]).hex(), rec["seq"]
        assert step.count_unwrapped == rec["count_unwrapped"], rec["seq"]
        assert step.missed_in_a_row == rec["missed_in_a_row"], rec["seq"]
        half = 1 << (cfg.encoder.counter_bits - 1)
        assert -half <= rec["count"] < half, rec["seq"]  # the rig's counter, as it wraps
    assert missing == res.encoder_missing
    assert (missing >= 6) == ("lost" in name)
    # the runs did something: commands moved and (except the faulted ones) the loop ran
    assert len({rec["command_applied"] for rec in cycles}) > 50
    assert sup.state is State(end if end == "fault" else "running")


# ---- starting ----------------------------------------------------------------------------


def test_starting_sends_mode_0_until_the_first_measurement_then_runs():
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    ref = build_controller(cfg)
    rig = Counts(cfg, d=3)
    for n in range(4):  # no measurement yet (max_missed_cycles = 10: no fault)
        step = sup.step(n, None, skipped=0, setpoint=50.0)
        assert step.state is State.INIT
        assert step.command.mode == CommandMode.OFF and not step.command.enable
        assert step.command.value == 0.0 and not step.command.fault_reset
    step = sup.step(4, rig.at(4), skipped=0, setpoint=50.0)
    assert step.state is State.RUNNING
    assert any("-> running: rig enabled" in m for _, m in step.events)
    assert step.command.mode == CommandMode.TORQUE and step.command.enable
    assert close(step.command.value, ref.step(50.0, 0.0).u)  # the controller's first step
    step = sup.step(5, rig.at(5), skipped=0, setpoint=50.0)
    assert close(step.command.value, ref.step(50.0, rig.speed(cfg)).u)
    dulf = Supervisor.from_config(_cfg(DULF), armed=True)  # limits.command_mode: voltage
    assert dulf.step(0, Measurement(0, 0, OK), skipped=0, setpoint=1.0).command.mode == 2


# ---- a latched fault at start --------------------------------------------------------------


def _reset_until_fault(cfg, limit: int = 50):
    """A rig whose fault never clears: each cycle's (state, fault_reset, mode) until FAULT."""
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg)
    out = []
    for n in range(limit):
        step = sup.step(n, rig.at(n, FAULTED), skipped=0, setpoint=50.0)
        assert step.command.mode == CommandMode.OFF and not step.command.enable
        assert step.command.value == 0.0
        out.append((step.state, int(step.command.fault_reset)))
        if step.state is State.FAULT:
            break
    return sup, out


def test_a_latched_fault_at_start_is_reset_by_edges_then_faults():
    """resetting: mode 0, fault_reset 0, 1, 0, 1, ... one level per cycle; the fault never
    clears: FAULT (mode 0, no reset level), left only by a new supervisor."""
    cfg = _cfg()
    sup, out = _reset_until_fault(cfg)
    states = [s for s, _ in out]
    levels = [lv for s, lv in out if s is State.ARMED]
    assert states[-1] is State.FAULT and out[-1][1] == 0
    assert states[:-1] == [State.ARMED] * (len(out) - 1)
    assert levels == [n % 2 for n in range(len(levels))]  # 0 first: a rising edge each 1
    assert sum(levels) >= RESET_ATTEMPTS  # it tried (the exact count: the next test)
    assert f"after {RESET_ATTEMPTS} reset edges" in sup.fault_reason
    rig = Counts(cfg)
    for n in range(len(out), len(out) + 3):  # a healthy rig now changes nothing
        step = sup.step(n, rig.at(n), skipped=0, setpoint=50.0)
        assert step.state is State.FAULT and step.command.mode == CommandMode.OFF


def test_a_latched_fault_gets_exactly_reset_attempts_edges_then_the_next_cycle_faults():
    """RESET_ATTEMPTS edges (0,1 pairs), then the cycle after the last 1 (whose ENCODER shows
    whether it cleared) is FAULT."""
    _, out = _reset_until_fault(_cfg())
    assert out == [(State.ARMED, n % 2) for n in range(2 * RESET_ATTEMPTS)] + [(State.FAULT, 0)]


@pytest.mark.parametrize("clears_after", range(1, 2 * RESET_ATTEMPTS + 1))
def test_a_latched_fault_that_clears_runs_and_steps_the_controller_that_cycle(clears_after):
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    ref = build_controller(cfg)
    rig = Counts(cfg, d=4)
    for n in range(clears_after):
        step = sup.step(n, rig.at(n, FAULTED), skipped=0, setpoint=50.0)
        assert step.state is State.ARMED
        assert step.command.fault_reset == bool(n % 2)
    n = clears_after
    step = sup.step(n, rig.at(n), skipped=0, setpoint=50.0)
    assert step.state is State.RUNNING
    assert any("cleared" in m for _, m in step.events)
    assert step.command.mode == CommandMode.TORQUE and step.command.enable
    assert not step.command.fault_reset
    assert close(step.speed_rad_s, rig.speed(cfg))
    want = ref.step(50.0, rig.speed(cfg))  # the controller's first step is this cycle's
    assert close(step.command.value, want.u) and close(step.command_raw, want.u_unlimited)


# ---- a rig fault while running -------------------------------------------------------------


@pytest.mark.parametrize(
    ("bits", "named"),
    [
        (RigStatus.FAULT, ()),
        (RigStatus.FAULT | RigStatus.WATCHDOG_TRIPPED, ("watchdog_tripped",)),
        (RigStatus.FAULT | RigStatus.SYNC_LOST, ("sync_lost",)),
        (
            RigStatus.FAULT | RigStatus.WATCHDOG_TRIPPED | RigStatus.SYNC_LOST,
            ("watchdog_tripped", "sync_lost"),
        ),
    ],
)
def test_a_rig_fault_while_running_is_fault_with_mode_0_at_that_cycle(bits, named):
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg, d=2)
    for step in _run_to_running(sup, cfg, rig, 10, 50.0):
        assert step.state is State.RUNNING and step.command.mode == CommandMode.TORQUE
    step = sup.step(10, rig.at(10, OK | int(bits)), skipped=0, setpoint=50.0)
    assert step.state is State.FAULT
    assert step.command.mode == CommandMode.OFF and not step.command.enable
    assert step.command.value == 0.0
    reason = sup.fault_reason
    assert "rig fault" in reason
    for word in ("watchdog_tripped", "sync_lost"):
        assert (word in reason) == (word in named), reason
    assert any(level == "error" and reason in m for level, m in step.events)
    step = sup.step(11, rig.at(11), skipped=0, setpoint=50.0)  # cleared: still FAULT
    assert step.state is State.FAULT and step.command.mode == CommandMode.OFF


# ---- missing measurements ------------------------------------------------------------------


def test_a_missing_measurement_holds_speed_and_counts_and_still_commands():
    cfg = _cfg()
    sup = Supervisor.from_config(cfg, armed=True)
    ref = build_controller(cfg)
    rig = Counts(cfg, d=5, c0=1234)
    sp = 20.0
    last = _run_to_running(sup, cfg, rig, 6, sp, ref)[-1]
    held = rig.speed(cfg)
    assert close(last.speed_rad_s, held)
    for n in range(6, 6 + cfg.timing.max_missed_cycles):
        step = sup.step(n, None, skipped=0, setpoint=sp)
        assert step.state is State.RUNNING and step.encoder_missing
        assert step.missed_in_a_row == n - 5
        assert step.speed_rad_s == last.speed_rad_s
        assert step.count == last.count and step.count_unwrapped == last.count_unwrapped
        assert step.rig_time_us == last.rig_time_us and step.status == last.status
        assert step.command.mode == CommandMode.TORQUE and step.command.enable
        assert close(step.command.value, ref.step(sp, held).u)  # from the held speed
    # the next measurement: back to normal, speed over the whole gap (dn = 11 periods)
    n = 6 + cfg.timing.max_missed_cycles
    step = sup.step(n, rig.at(n), skipped=0, setpoint=sp)
    assert step.state is State.RUNNING and step.missed_in_a_row == 0
    assert close(step.speed_rad_s, held)


@pytest.mark.parametrize("limit", [1, 3, 10])
def test_max_missed_cycles_in_a_row_is_fine_one_more_is_fault(limit):
    cfg = _cfg(timing__max_missed_cycles=limit)
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg, d=1)
    _run_to_running(sup, cfg, rig, 3, 10.0)
    n = 3
    for _ in range(2):  # twice: a measurement in between starts the count again
        for k in range(limit):
            step = sup.step(n, None, skipped=0, setpoint=10.0)
            assert step.state is State.RUNNING and step.missed_in_a_row == k + 1
            assert step.command.mode == CommandMode.TORQUE
            n += 1
        assert sup.step(n, rig.at(n), skipped=0, setpoint=10.0).state is State.RUNNING
        n += 1
    for _ in range(limit):
        sup.step(n, None, skipped=0, setpoint=10.0)
        n += 1
    step = sup.step(n, None, skipped=0, setpoint=10.0)
    assert step.state is State.FAULT and step.missed_in_a_row == limit + 1
    assert step.command.mode == CommandMode.OFF and not step.command.enable
    assert f"max_missed_cycles = {limit}" in sup.fault_reason


@pytest.mark.parametrize("k", [1, 4, 9])
def test_skipped_deadlines_count_toward_the_limit(k):
    """skipped=k then a missing measurement is k+1 in a row; with limit = k that is FAULT,
    with limit = k+1 it is fine. A measurement after k skipped: k in a row (fine at k)."""
    for limit, faults in ((k, True), (k + 1, False)):
        cfg = _cfg(timing__max_missed_cycles=limit)
        sup = Supervisor.from_config(cfg, armed=True)
        rig = Counts(cfg, d=1)
        _run_to_running(sup, cfg, rig, 3, 10.0)
        step = sup.step(3 + k, None, skipped=k, setpoint=10.0)
        assert step.missed_in_a_row == k + 1
        assert (step.state is State.FAULT) == faults, (limit, step.state)
        assert (step.command.mode == CommandMode.OFF) == faults
    cfg = _cfg(timing__max_missed_cycles=k)
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg, d=1)
    _run_to_running(sup, cfg, rig, 3, 10.0)
    assert sup.step(3 + k, rig.at(3 + k), skipped=k, setpoint=10.0).state is State.RUNNING
    # k skipped then one missing then a measurement: k + 1 in a row, the limit was k + 1
    cfg = _cfg(timing__max_missed_cycles=k + 1)
    sup = Supervisor.from_config(cfg, armed=True)
    _run_to_running(sup, cfg, rig, 3, 10.0)
    sup.step(3 + k, None, skipped=k, setpoint=10.0)
    step = sup.step(4 + k, None, skipped=0, setpoint=10.0)
    assert step.state is State.FAULT and step.missed_in_a_row == k + 2
    # skipped=k+1 with a measurement, limit k: k+1 deadlines without one is FAULT
    cfg = _cfg(timing__max_missed_cycles=k)
    sup = Supervisor.from_config(cfg, armed=True)
    _run_to_running(sup, cfg, rig, 3, 10.0)
    assert sup.step(4 + k, rig.at(4 + k), skipped=k + 1, setpoint=10.0).state is State.FAULT


# ---- the controller's grid: one step per skipped deadline ---------------------------------


@pytest.mark.parametrize("path", [STABLE, DULF])
@pytest.mark.parametrize("k", [1, 3, 7])
def test_the_controller_is_stepped_once_per_skipped_deadline_plus_once(path, k):
    """skipped=k and the cycle's measurement missing: k+1 controller steps with the held
    speed (an independent controller stepped so gives the same command; k or k+2 do not)."""
    cfg = _cfg(path, timing__max_missed_cycles=50)
    sup = Supervisor.from_config(cfg, armed=True)
    ref = build_controller(cfg)
    rig = Counts(cfg, d=3)
    sp = 5.0
    _run_to_running(sup, cfg, rig, 8, sp, ref)
    held = rig.speed(cfg)
    n = 8
    for gap in (k, 0, k):
        n += gap
        step = sup.step(n, None, skipped=gap, setpoint=sp)
        assert step.state is State.RUNNING
        outs = [ref.step(sp, held).copy() for _ in range(gap + 1)]
        want = outs[-1]
        assert close(step.command.value, want.u), (gap, step.command.value, want.u)
        assert close(step.command_raw, want.u_unlimited)
        assert close(step.integrator_state, want.integral)
        n += 1
    # the check can tell k from k +- 1 steps: the commands of neighbouring steps differ
    assert len({round(o.u_unlimited, 12) for o in outs}) == len(outs)


def test_skipped_deadlines_are_stepped_with_the_held_measurement_before_the_new_one():
    """docs/daemon.md: after an overrun 'the controller is stepped once per skipped deadline
    with the held measurement', then this cycle's step with this cycle's measurement."""
    cfg = _cfg(timing__max_missed_cycles=50)
    sup = Supervisor.from_config(cfg, armed=True)
    ref = build_controller(cfg)
    slow, fast = Counts(cfg, d=2), Counts(cfg, d=6)
    sp = 5.0
    _run_to_running(sup, cfg, slow, 8, sp, ref)
    k = 3
    n = 8 + k
    m = Measurement(to_counter(7 * 2 + (k + 1) * 6, 32), n * 1000 % RIG_TIME_WRAP_US, OK)
    step = sup.step(n, m, skipped=k, setpoint=sp)
    assert close(step.speed_rad_s, fast.speed(cfg))
    for _ in range(k):
        ref.step(sp, slow.speed(cfg))
    assert close(step.command.value, ref.step(sp, fast.speed(cfg)).u)


# ---- the drive's saturation bit ------------------------------------------------------------


@pytest.mark.parametrize("skipped", [0, 2])
def test_the_drives_saturation_bit_reaches_the_controller(skipped):
    """With DRIVE_SATURATED set the commands are those of a controller stepped with
    drive_saturated=True, which here differ from the unsaturated ones (the integral holds)."""
    cfg = _cfg(timing__max_missed_cycles=50)
    sup = Supervisor.from_config(cfg, armed=True)
    with_bit, without = build_controller(cfg), build_controller(cfg)
    rig = Counts(cfg, d=0)
    sp = 1.0  # small: the clamp stays out of it, only the drive's bit limits
    sat = OK | int(RigStatus.DRIVE_SATURATED)
    differs = False
    n = 0
    for i in range(8):
        gap = skipped if i >= 2 else 0
        n += gap
        step = sup.step(n, rig.at(n, sat), skipped=gap, setpoint=sp)
        assert step.state is State.RUNNING and step.drive_saturated
        for _ in range(gap + 1):
            a = with_bit.step(sp, 0.0, drive_saturated=True)
            b = without.step(sp, 0.0, drive_saturated=False)
        assert abs(a.u_unlimited) < cfg.limits.output_max  # not clamped
        assert step.command.value == a.u and step.command_raw == a.u_unlimited
        assert step.integrator_state == a.integral
        assert step.command.saturated  # the drive limited it: anti-windup active
        differs |= a.u != b.u
        n += 1
    assert differs  # the bit changes the output: the check can see it lost
    # the bit cleared: the integral moves again like the plain controller's
    step = sup.step(n, rig.at(n), skipped=0, setpoint=sp)
    assert not step.drive_saturated
    assert step.command.value == with_bit.step(sp, 0.0).u


# ---- speed from counts ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("bits", "d", "c0", "t0", "count_wraps", "time_wraps"),
    [
        (32, 7, 0, 0, False, False),
        (32, -5, 100, 1000, False, False),
        (16, 211, 2**15 - 2000, 0, True, False),  # the 16-bit counter wraps after ~10 cycles
        (16, -300, -(2**15) + 1500, 0, True, False),  # and downwards
        (32, 40, 2**31 - 100, 0, True, False),  # 32-bit wrap
        (32, 9, 0, RIG_TIME_WRAP_US - 3500, False, True),  # rig time wraps at 2**16 us
        (12, 100, 1500, RIG_TIME_WRAP_US - 2500, True, True),  # both
    ],
)
def test_speed_from_counts_is_the_closed_form_across_wraps(
    bits, d, c0, t0, count_wraps, time_wraps
):
    cfg = _cfg(encoder__counter_bits=bits)
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg, d=d, c0=c0, t0_us=t0)
    want = rig.speed(cfg)
    assert want != 0
    wrapped = time_wrapped = False
    prev = None
    for n in range(30):
        m = rig.at(n)
        step = sup.step(n, m, skipped=0, setpoint=0.0)
        assert step.state is State.RUNNING
        if prev is not None:
            assert close(step.speed_rad_s, want), (n, step.speed_rad_s, want)
            wrapped |= (m.count - prev.count) != d
            time_wrapped |= m.rig_time_us < prev.rig_time_us
        assert step.count == m.count
        assert step.count_unwrapped == to_counter(c0, bits) + n * d
        prev = m
    assert (wrapped, time_wrapped) == (count_wraps, time_wraps)  # the case does what it says


@pytest.mark.parametrize("k", [30, 70, 140])
def test_speed_over_a_gap_longer_than_the_rig_clock_counts_its_wraps(k):
    """k deadlines skipped (k ms > 65.536 ms for 70 and 140): the rig time advanced
    (k+1) * 1000 us modulo 2**16; speed = counts moved / ((k+1) T)."""
    cfg = _cfg(timing__max_missed_cycles=200)
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg, d=13, t0_us=500)
    _run_to_running(sup, cfg, rig, 5, 0.0)
    n = 5 + k
    step = sup.step(n, rig.at(n), skipped=k, setpoint=0.0)
    assert step.state is State.RUNNING
    assert close(step.speed_rad_s, rig.speed(cfg))


def test_the_speed_filter_converges_to_the_closed_form():
    """At rest, then d counts per cycle: with encoder.speed_filter_s = tau the speed is the
    first-order step response want * (1 - q**j), q = exp(-T/tau), j cycles after the start."""
    tau, d, start = 0.005, 11, 10
    cfg = _cfg(encoder__speed_filter_s=tau)
    sup = Supervisor.from_config(cfg, armed=True)
    rig = Counts(cfg, d=d)
    want = rig.speed(cfg)
    q = math.exp(-cfg.timing.period_s / tau)
    for n in range(start + 80):
        count = d * max(0, n - start)
        step = sup.step(n, Measurement(count, n * 1000, OK), skipped=0, setpoint=0.0)
        j = max(0, n - start)
        assert close(step.speed_rad_s, want * (1.0 - q**j)), (n, step.speed_rad_s)
    assert abs(step.speed_rad_s - want) < 1e-6 * want  # converged


# ---- rate limit: command_raw and rate_limited ----------------------------------------------


def test_rate_limited_and_command_raw_follow_the_stated_limits():
    rate = 100.0  # N m/s: 0.1 N m per 1 ms cycle
    cfg = _cfg(limits__rate_limit_per_s=rate)
    lo, hi, du = cfg.limits.lower, cfg.limits.output_max, rate * cfg.timing.period_s
    sup = Supervisor.from_config(cfg, armed=True)
    ref = build_controller(cfg)
    rig = Counts(cfg, d=0)
    u_prev = 0.0
    seen = {"rate": 0, "clamp_high": 0, "clamp_low": 0, "free": 0}
    for n in range(300):
        sp = 50.0 if n < 80 else -50.0  # up to the upper clamp, then down to the lower one
        step = sup.step(n, rig.at(n), skipped=0, setpoint=sp)
        raw = ref.step(sp, 0.0).u_unlimited
        assert close(step.command_raw, raw)
        clamped = min(max(step.command_raw, lo), hi)
        applied = min(max(clamped, u_prev - du), u_prev + du)
        assert close(step.command.value, applied), n
        assert step.rate_limited == (not close(applied, clamped)), n
        if step.rate_limited:
            seen["rate"] += 1
        elif not close(clamped, step.command_raw):
            seen["clamp_high" if clamped == hi else "clamp_low"] += 1
            assert step.command.saturated
        else:
            seen["free"] += 1
        u_prev = step.command.value
    assert seen["rate"] >= 60 and seen["clamp_high"] >= 5 and seen["clamp_low"] >= 5, seen
