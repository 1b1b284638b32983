"""The controller every law runs in: limits, anti-windup, faults and bumpless switching.

A *law* computes the unlimited command from setpoint and measurement and keeps its own
state; :class:`Controller` wraps one law with :class:`~hil.control.limits.Limits`, and is
what the daemon calls once per cycle::

    out = ctrl.step(setpoint, measurement, drive_saturated=status_bit)
    send(out.u)

Law interface (:class:`ControlLaw`, a ``typing.Protocol``: every law in ``hil/control``
satisfies it structurally):

- ``output(r, y) -> u_unlimited``: advances the law's operators by one sample;
- ``commit(excess, sat_dir)``: updates the integral state with anti-windup. ``excess`` is
  u_clamped - u_unlimited (what back-calculation feeds back); ``sat_dir`` is +1 when the
  command was limited from above by the clamp, the rate limit or the drive's status bit,
  -1 from below, 0 when not limited. Back-calculation acts on the clamp's excess only: fed
  the rate limiter's excess with Kt = 1/T it would cancel the proportional action and
  stall the command at its first rate-limited step; rate limiting and the drive's bit
  (whose applied value is unknown) use the conditional rule instead;
- ``integral``: the integral state (command units); ``reset()``;
- ``initialise(u, r, y)``: states set so that the law, evaluated on (r, y), gives ``u``
  (the bumpless start of a new law from the old one's command);
- ``set_anti_windup(method, tracking_gain)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from hil.control.limits import Limits

_isfinite = math.isfinite


@dataclass(slots=True)
class ControlOutput:
    """One step's result. :class:`Controller` returns the same object every step:
    :meth:`copy` it to keep it."""

    u: float = 0.0
    u_unlimited: float = 0.0
    saturated: bool = False
    integral: float = 0.0
    fault: bool = False

    def copy(self) -> ControlOutput:
        return ControlOutput(self.u, self.u_unlimited, self.saturated, self.integral, self.fault)


class ControlLaw(Protocol):
    """What :class:`Controller` needs of a law (see the module docstring for each call)."""

    integral: float

    def output(self, r: float, y: float) -> float: ...
    def commit(self, excess: float, sat_dir: int) -> None: ...
    def reset(self) -> None: ...
    def initialise(self, u: float, r: float, y: float) -> None: ...
    def set_anti_windup(self, method: str, tracking_gain: float | None) -> None: ...


class Controller:
    """One law + limits, stepped once per period. See the module docstring."""

    __slots__ = (
        "law",
        "limits",
        "period",
        "_out",
        "_u_prev",
        "_hi",
        "_lo",
        "_du",
        "_has_last",
        "_r_last",
        "_y_last",
    )

    def __init__(self, law: ControlLaw, limits: Limits, period: float):
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self.period = float(period)
        self._out = ControlOutput()
        self._u_prev = 0.0
        self._has_last = False
        self._r_last = self._y_last = 0.0
        self.law = law
        self.set_limits(limits)

    def set_limits(self, limits: Limits) -> None:
        """New limits (take effect at the next step; the command is not re-initialised)."""
        self.limits = limits
        self._hi = limits.upper
        self._lo = limits.lower
        self._du = None if limits.rate_per_s is None else limits.rate_per_s * self.period
        self.law.set_anti_windup(limits.anti_windup, limits.tracking_gain)

    @property
    def command(self) -> float:
        """The last command sent (0 at rest)."""
        return self._u_prev

    def reset(self, u: float = 0.0) -> None:
        """Back to rest; the rate limit starts from ``u``."""
        self.law.reset()
        self._u_prev = self.limits.clamp(float(u))
        self._has_last = False
        out = self._out
        out.u = out.u_unlimited = self._u_prev
        out.saturated = out.fault = False
        out.integral = 0.0

    def switch(self, law: ControlLaw, limits: Limits | None = None) -> None:
        """Bumpless change to ``law`` (new parameters or a different law) while running.

        The new law's states are initialised from the last command and the last (setpoint,
        measurement), so its first output continues the old command: the integral state
        takes the difference, the operators start from a constant history.
        """
        if limits is not None:
            self.limits = limits
        self.law = law
        self.set_limits(self.limits)
        if self._has_last:
            law.initialise(self._u_prev, self._r_last, self._y_last)
            if not _isfinite(law.integral):
                law.reset()

    def _hold(self, drive_saturated: bool) -> ControlOutput:
        """A fault step: the last command again, states untouched."""
        out = self._out
        out.u = out.u_unlimited = self._u_prev
        out.saturated = bool(drive_saturated)
        out.integral = self.law.integral
        out.fault = True
        return out

    def step(
        self, setpoint: float, measurement: float, *, drive_saturated: bool = False
    ) -> ControlOutput:
        out = self._out
        law = self.law
        u_prev = self._u_prev
        if not (_isfinite(setpoint) and _isfinite(measurement)):
            return self._hold(drive_saturated)
        u_un = law.output(setpoint, measurement)
        if not _isfinite(u_un):
            # the law overflowed (huge but finite inputs): hold, and restart its states
            law.initialise(u_prev, setpoint, measurement)
            if not _isfinite(law.integral):
                law.reset()
            return self._hold(drive_saturated)
        u = u_un
        if u > self._hi:
            u = self._hi
        elif u < self._lo:
            u = self._lo
        u_c = u
        du = self._du
        if du is not None:
            if u > u_prev + du:
                u = u_prev + du
            elif u < u_prev - du:
                u = u_prev - du
        sat_dir = 1 if u < u_un else (-1 if u > u_un else 0)
        if drive_saturated and sat_dir == 0:
            # the drive limited the command in force (its value unknown here)
            sat_dir = 1 if u_prev > 0 else (-1 if u_prev < 0 else 0)
        law.commit(u_c - u_un, sat_dir)
        self._u_prev = u
        self._has_last = True
        self._r_last = setpoint
        self._y_last = measurement
        out.u = u
        out.u_unlimited = u_un
        out.saturated = sat_dir != 0 or bool(drive_saturated)
        out.integral = law.integral
        out.fault = False
        return out


class IntegralLaw:
    """u = I + P + D with an integer integrator I: PID^k, PID, PI and the split FO-PI.

    - P = Kp*(-y) (set-point-I, Ma & Hori Fig. 6) or Kp*e (error weighting);
    - D = Kd * deriv(-y) or Kd * deriv(e), ``deriv`` a fractional operator (GL D^k,
      constant-cost D^k, or GL D^1 with L = 1: the backward difference), or none;
    - I_n = I_{n-1} + T * (Ki * g(e_n) + Kt*(u_n - u_unlimited_n)), where ``g`` is the
      identity (integer PI/PID/PID^k) or an operator for s^(1-alpha) (split FO-PI:
      Ki/s^alpha = Ki * s^(1-alpha) * (1/s), so I is the whole fractional I term).
      The current error is included (backward Euler).
    """

    __slots__ = (
        "kp",
        "ki",
        "kd",
        "period",
        "deriv",
        "pre",
        "p_on_error",
        "d_on_error",
        "integral",
        "_inc",
        "_method",
        "_kt_T",
    )

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        period: float,
        *,
        deriv=None,
        pre=None,
        p_on_error: bool = False,
        d_on_error: bool = False,
    ):
        self.kp = float(kp)
        self.ki = float(ki)
        self.kd = float(kd)
        self.period = float(period)
        self.deriv = deriv
        self.pre = pre
        self.p_on_error = p_on_error
        self.d_on_error = d_on_error
        self.integral = 0.0
        self._inc = 0.0
        self.set_anti_windup("back_calculation", None)

    @property
    def integrator_feedthrough(self) -> float:
        return self.period

    def set_anti_windup(self, method: str, tracking_gain: float | None) -> None:
        self._method = method
        kt = 1.0 / self.period if tracking_gain is None else tracking_gain
        self._kt_T = kt * self.period

    def reset(self) -> None:
        self.integral = 0.0
        self._inc = 0.0
        if self.deriv is not None:
            self.deriv.reset()
        if self.pre is not None:
            self.pre.reset()

    def output(self, r: float, y: float) -> float:
        e = r - y
        d = 0.0
        if self.deriv is not None:
            d = self.deriv.step(e if self.d_on_error else -y)
        pd = self.kp * (e if self.p_on_error else -y) + self.kd * d
        g = e if self.pre is None else self.pre.step(e)
        inc = self.period * self.ki * g
        self._inc = inc
        return self.integral + inc + pd

    def commit(self, excess: float, sat_dir: int) -> None:
        inc = self._inc
        method = self._method
        if method == "none" or sat_dir == 0:
            self.integral += inc
        elif method == "back_calculation" and excess != 0.0:
            self.integral += inc + self._kt_T * excess
        elif (inc > 0) != (sat_dir > 0):  # conditional: only what pulls out of the limit
            self.integral += inc

    def initialise(self, u: float, r: float, y: float) -> None:
        e = r - y
        d = 0.0
        if self.deriv is not None:
            x = e if self.d_on_error else -y
            self.deriv.prime(x)
            d = x * self.deriv.primed_gain
        if self.pre is not None:
            self.pre.prime(e)
        self.integral = u - (self.kp * (e if self.p_on_error else -y) + self.kd * d)
        self._inc = 0.0
