"""The daemon's supervisor: one control cycle from measurement to command, sans I/O.

Given cycle ``n``'s measurement (or None: missing), how many deadlines were skipped just
before it and the setpoint, :meth:`Supervisor.step` returns the command, the fields of the
cycle record and the events. No bus, no clock, no sink: :class:`~hil.daemon.loop.ControlLoop`
owns time and I/O, and a rig layer (:class:`~hil.daemon.rig.RigLink`) maps frames to
:class:`Measurement` and :class:`Command` to frames, so another rig profile (CiA 402) can sit
under the same supervisor. Like the emulator's ``handle``/``poll``, it is tested on its own.

The rules it keeps (docs/design.md, "One control cycle" and "Missed or late data"):

- States: ``starting`` (mode 0 until a measurement arrives) -> ``running``; a latched rig
  fault at start -> ``resetting``: a fault-reset *edge* (0 then 1, one per cycle) until the
  fault clears; still latched after :data:`RESET_ATTEMPTS` edges: ``fault``. A rig fault while
  running is ``fault``. ``fault`` sends mode 0 and is left only by a new supervisor.
- A missing measurement repeats the last one (speed held) and still gives a command.
  Skipped deadlines and missing measurements in a row count toward
  ``max_missed_cycles``; one more is ``fault``.
- The controller is stepped once per skipped deadline, on the sample held over those
  deadlines (the last one before this cycle's), then once on this cycle's, so its operators
  keep a uniform grid; the drive's saturation bit is fed to it (anti-windup).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import NamedTuple

from drivers.encoder import CountUnwrapper, EncoderParams, SpeedEstimator
from hil.control.base import Controller

#: fault-reset edges tried before a rig fault that does not clear is a FAULT
RESET_ATTEMPTS = 3


class RigStatus(enum.IntFlag):
    """The rig's status flags of one measurement (bit i as the ENCODER frame's status bits)."""

    ENABLED = 1
    WATCHDOG_TRIPPED = 2
    FAULT = 4
    DRIVE_SATURATED = 8
    BOOTED = 16
    SYNC_LOST = 32


class CommandMode(enum.IntEnum):
    """What a command's value is (the values are the hilrig COMMAND.mode values)."""

    OFF = 0
    TORQUE = 1  # N m
    VOLTAGE = 2  # V

    @classmethod
    def from_config(cls, name: str) -> CommandMode:
        """``limits.command_mode`` (``torque`` or ``voltage``) as a mode."""
        return cls[name.upper()]


class State(enum.StrEnum):
    """The supervisor's states, as logged in the cycle record's ``state``."""

    STARTING = "starting"
    RESETTING = "resetting"
    RUNNING = "running"
    FAULT = "fault"


class Measurement(NamedTuple):
    """One cycle's sample from the rig."""

    count: int  #: raw encoder count, as the rig's counter wraps
    rig_time_us: int  #: the rig's clock at the sample (wraps at 2**16 us)
    status: int  #: :class:`RigStatus` flags


class Command(NamedTuple):
    """One cycle's command to the rig."""

    value: float = 0.0  #: N m or V, by ``mode``
    mode: CommandMode = CommandMode.OFF
    enable: bool = False
    fault_reset: bool = False
    saturated: bool = False  #: the daemon limited the command (clamp, rate or drive bit)


OFF = Command()
_RESET = Command(fault_reset=True)
# plain ints: an IntFlag ``&`` builds an enum member, ~1 us a cycle
_FAULT, _DRIVE_SATURATED = int(RigStatus.FAULT), int(RigStatus.DRIVE_SATURATED)


@dataclass(slots=True)
class CycleStep:
    """What :meth:`Supervisor.step` decided, with the record fields it knows.

    The supervisor returns the same object every step (as ``Controller`` does its output):
    read it before the next step.
    """

    command: Command
    state: State
    count: int  #: raw count of the measurement used (held when missing)
    count_unwrapped: int
    rig_time_us: int
    status: int
    speed_rad_s: float
    drive_saturated: bool
    command_raw: float = 0.0  #: the controller's unlimited output (0 when not running)
    integrator_state: float = 0.0
    rate_limited: bool = False
    encoder_missing: bool = False
    missed_in_a_row: int = 0
    events: list[tuple[str, str]] = field(default_factory=list)


@dataclass
class SupervisorCounters:
    """What the supervisor counted over a run."""

    encoder_missing: int = 0
    running_cycles: int = 0
    saturated_cycles: int = 0


class Supervisor:
    """States, missed data, the reset edge and the controller call of one run."""

    def __init__(
        self,
        controller: Controller,
        *,
        period_s: float,
        encoder: EncoderParams,
        command_mode: CommandMode,
        max_missed_cycles: int,
        output_limits: tuple[float, float],
    ):
        self.controller = controller
        self.period_s = period_s
        self.command_mode = CommandMode(command_mode)
        self.max_missed = max_missed_cycles
        self.lower, self.upper = output_limits
        self.state = State.STARTING
        self.fault_reason = ""
        self.counters = SupervisorCounters()
        self._unwrap = CountUnwrapper(encoder.counter_bits)
        self._speed = SpeedEstimator(encoder)
        self._held = Measurement(0, 0, 0)
        self._count = 0
        self._speed_rad_s = 0.0
        self._last_n: int | None = None
        self._missed_row = 0
        self._reset_phase = 0
        self._reset_tries = 0
        self._out = CycleStep(OFF, self.state, 0, 0, 0, 0, 0.0, False)

    @classmethod
    def from_config(cls, cfg, controller: Controller | None = None) -> Supervisor:
        """The supervisor of an experiment config (its controller built unless given)."""
        from hil.daemon.controller_builder import build_controller

        return cls(
            controller or build_controller(cfg),
            period_s=cfg.timing.period_s,
            encoder=cfg.encoder,
            command_mode=CommandMode.from_config(cfg.limits.command_mode),
            max_missed_cycles=cfg.timing.max_missed_cycles,
            output_limits=(cfg.limits.lower, cfg.limits.output_max),
        )

    # ---- the cycle ----------------------------------------------------------------------

    def step(
        self, n: int, measurement: Measurement | None, *, skipped: int, setpoint: float
    ) -> CycleStep:
        """Cycle ``n`` (deadline index): ``skipped`` deadlines passed unserved just before it."""
        out = self._out
        events = out.events
        events.clear()
        held = (self._speed_rad_s, bool(self._held.status & _DRIVE_SATURATED))
        gap = self._measure(n, measurement, skipped, events)
        rig_fault = measurement is not None and bool(measurement.status & _FAULT)
        if rig_fault or gap > self.max_missed or self.state is not State.RUNNING:
            self._transition(gap, measurement, rig_fault, events)
        reset = self._reset_edge(events) if self.state is State.RESETTING else False
        m = self._held
        out.count, out.count_unwrapped, out.rig_time_us = m.count, self._count, m.rig_time_us
        out.status, out.speed_rad_s = m.status, self._speed_rad_s
        out.drive_saturated = bool(m.status & _DRIVE_SATURATED)
        out.encoder_missing, out.missed_in_a_row = measurement is None, self._missed_row
        out.command_raw = out.integrator_state = 0.0
        out.rate_limited = False
        if self.state is State.RUNNING:
            self._control(out, skipped, held, setpoint)
        else:
            out.command = _RESET if reset else OFF
        out.state = self.state
        return out

    def fault(self, why: str) -> list[tuple[str, str]]:
        """Enter ``fault`` from outside the cycle (the loop's lockstep abort, an error)."""
        events: list[tuple[str, str]] = []
        self._enter(State.FAULT, why, events)
        return events

    # ---- its parts ----------------------------------------------------------------------

    def _measure(
        self, n: int, m: Measurement | None, skipped: int, events: list[tuple[str, str]]
    ) -> int:
        """Take the measurement (or hold the last); the deadlines without one in a row."""
        self._missed_row += skipped
        if m is None:
            self.counters.encoder_missing += 1
            self._missed_row += 1
            if self._missed_row == 1:
                events.append(("warning", f"measurement of cycle {n} missing: last one repeated"))
            return self._missed_row
        self._count = self._unwrap.update(m.count)
        dn = 1 if self._last_n is None else n - self._last_n
        self._speed_rad_s = self._speed.update(self._count, m.rig_time_us, dn * self.period_s)
        self._held = m
        self._last_n = n
        gap, self._missed_row = self._missed_row, 0
        return gap

    def _transition(
        self, gap: int, m: Measurement | None, rig_fault: bool, events: list[tuple[str, str]]
    ) -> None:
        state = self.state
        if gap > self.max_missed:
            self._enter(
                State.FAULT,
                f"{gap} cycles in a row without ENCODER "
                f"(timing.max_missed_cycles = {self.max_missed})",
                events,
            )
        elif state is State.STARTING and m is not None:
            if rig_fault:
                self._enter(State.RESETTING, "rig reports a latched fault", events)
                self._reset_phase = self._reset_tries = 0
            else:
                self._enter(State.RUNNING, "rig ready", events)
        elif state is State.RESETTING and m is not None and not rig_fault:
            self._enter(State.RUNNING, "rig fault cleared", events)
        elif state is State.RUNNING and rig_fault:
            bits = (RigStatus.WATCHDOG_TRIPPED, RigStatus.SYNC_LOST)
            why = [b.name.lower() for b in bits if m.status & b]
            self._enter(
                State.FAULT, f"rig fault while running ({', '.join(why) or 'fault bit'})", events
            )

    def _reset_edge(self, events: list[tuple[str, str]]) -> bool:
        """This cycle's fault-reset level: 0, 1, 0, 1, ... (one edge per two cycles)."""
        reset = bool(self._reset_phase & 1)
        self._reset_phase += 1
        if reset:
            self._reset_tries += 1
        if self._reset_tries >= RESET_ATTEMPTS and not reset:  # the last edge did not clear it
            self._enter(
                State.FAULT, f"rig fault does not clear after {RESET_ATTEMPTS} reset edges", events
            )
        return reset and self.state is State.RESETTING

    def _control(
        self, out: CycleStep, skipped: int, held: tuple[float, bool], setpoint: float
    ) -> None:
        """The controller's step; first one per skipped deadline, on the sample held then."""
        ctrl = self.controller
        held_speed, held_sat = held
        for _ in range(skipped):  # keep the operators' grid uniform
            ctrl.step(setpoint, held_speed, drive_saturated=held_sat)
        u = ctrl.step(setpoint, out.speed_rad_s, drive_saturated=out.drive_saturated)
        raw = u.u_unlimited
        clamped = self.upper if raw > self.upper else (self.lower if raw < self.lower else raw)
        out.command = Command(u.u, self.command_mode, True, False, u.saturated)
        out.command_raw = raw
        out.integrator_state = u.integral
        out.rate_limited = u.u != clamped
        self.counters.running_cycles += 1
        self.counters.saturated_cycles += 1 if u.saturated else 0

    def _enter(self, state: State, why: str, events: list[tuple[str, str]]) -> None:
        if state is not self.state:
            level = "error" if state is State.FAULT else "info"
            events.append((level, f"state {self.state} -> {state}" + (f": {why}" if why else "")))
            self.state = state
            if state is State.FAULT:
                self.fault_reason = why
