"""The supervisor's trip rules: each looks at one cycle's numbers and names a fault, or not.

Pure: no clock of their own (the cycle index and the period give time), no I/O. Each rule
is off when its limit is None. The supervisor (:mod:`hil.daemon.cycle`) asks them once per
cycle and enters FAULT with the first cause found (docs/daemon.md, "Faults").
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TripLimits:
    """The configured trips (``limits.*`` and ``operation.*``), in SI units; None: off."""

    speed_trip_rad_s: float | None = None  #: |measured speed| beyond this
    following_error_rad_s: float | None = None  #: |setpoint - speed| beyond this ...
    following_error_s: float = 0.5  #: ... for longer than this
    stall_s: float | None = None  #: the command limited longer than this
    rig_heartbeat_timeout_s: float | None = None  #: no rig HEARTBEAT for longer than this

    @classmethod
    def from_config(cls, cfg) -> TripLimits:
        lim, op = cfg.limits, cfg.operation
        return cls(
            speed_trip_rad_s=lim.speed_trip_rad_s,
            following_error_rad_s=lim.following_error_rad_s,
            following_error_s=lim.following_error_s,
            stall_s=lim.stall_s,
            rig_heartbeat_timeout_s=op.rig_heartbeat_timeout_s,
        )


class Trips:
    """The per-cycle trip rules of one run, with the timers that need memory."""

    def __init__(self, limits: TripLimits, period_s: float):
        self.limits = limits
        self.period_s = period_s
        self._fe_cycles = _cycles(limits.following_error_s, period_s)
        self._stall_cycles = None if limits.stall_s is None else _cycles(limits.stall_s, period_s)
        self._fe_row = 0
        self._sat_row = 0

    def clear(self) -> None:
        """Restart the timers (a new run: ARMED -> RUNNING)."""
        self._fe_row = self._sat_row = 0

    def measured(self, speed_rad_s: float, setpoint_rad_s: float, cycles: int) -> str | None:
        """Before the controller: the measurement and the following error over ``cycles``."""
        if not math.isfinite(speed_rad_s):
            return f"non-finite measured speed ({speed_rad_s})"
        lim = self.limits
        trip = lim.speed_trip_rad_s
        if trip is not None and abs(speed_rad_s) > trip:
            return f"speed {speed_rad_s:.6g} rad/s beyond limits.speed_trip_rad_s = {trip:g} rad/s"
        fe = lim.following_error_rad_s
        if fe is None:
            return None
        err = setpoint_rad_s - speed_rad_s
        self._fe_row = self._fe_row + cycles if abs(err) > fe else 0
        if self._fe_row > self._fe_cycles:
            return (
                f"following error {err:.6g} rad/s beyond limits.following_error_rad_s = "
                f"{fe:g} for more than {lim.following_error_s:g} s"
            )
        return None

    def commanded(self, saturated: bool, controller_fault: bool, cycles: int) -> str | None:
        """After the controller: its own fault flag, and saturation held too long (a stall)."""
        if controller_fault:
            return "the controller's output is not finite (it holds its last command)"
        if self._stall_cycles is None:
            return None
        self._sat_row = self._sat_row + cycles if saturated else 0
        if self._sat_row > self._stall_cycles:
            return (
                f"command saturated for more than limits.stall_s = {self.limits.stall_s:g} s "
                "(stall)"
            )
        return None

    def heartbeat(self, now_s: float | None, last_heard_s: float | None) -> str | None:
        """No rig HEARTBEAT for longer than the timeout (None: not checked at all)."""
        timeout = self.limits.rig_heartbeat_timeout_s
        if timeout is None or now_s is None or last_heard_s is None:
            return None
        if now_s - last_heard_s > timeout:
            return (
                f"no rig HEARTBEAT for {now_s - last_heard_s:.3g} s "
                f"(operation.rig_heartbeat_timeout_s = {timeout:g})"
            )
        return None


def _cycles(seconds: float, period_s: float) -> int:
    """Whole cycles in ``seconds`` (a limit of k cycles trips on cycle k+1)."""
    return max(0, round(seconds / period_s))
