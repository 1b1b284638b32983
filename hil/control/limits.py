"""Command limits and anti-windup settings shared by every control law.

The :class:`~hil.control.base.Controller` applies, in this order: the law's unlimited
command ``u_unlimited``; the clamp to [lower, upper]; the rate limit
(|u_n - u_{n-1}| <= rate * T). The command after both is ``u`` ("u_applied"), and the
step reports ``saturated`` when either limited it or the drive's status bit is set.

Back-calculation feeds back the clamp's excess. The rate limit and the drive's own
saturation (status bit; its applied value is not known here) count as saturation through
the conditional rule, whatever the method: the integral state does not move further in the
limited direction. (Feeding the rate limiter's excess back with Kt = 1/T would cancel the
proportional action every step and stall the command at its first rate-limited value.)

Anti-windup methods:

- ``back_calculation`` (Åström & Hägglund): the integrating element's input gets
  ``Kt * (u - u_unlimited)``. For the integer integrator (PID^k, PI, PID, split FO-PI),
  I_n = I_{n-1} + T*(v_n + Kt*(u_n - u_unlimited_n)), in the same step. For a non-split
  fractional integral (IIR, GL or constant-cost s^-alpha), the operator has feedthrough and
  its output is needed before the limit is known, so the correction enters its input at the
  next step and then stays in its memory like any other input: through s^-alpha the excess
  is removed algebraically (a t^(alpha-1) tail), not exponentially. Kt = null means
  1/d0, with d0 the integrating element's feedthrough (T for the integer integrator,
  T^alpha for GL): the excess is removed in one step.
- ``conditional`` (clamping): the integral state does not move in the direction that
  drives the command further into the limit; for a non-split fractional integral the
  decision uses the previous step's saturation (same reason).
- ``none``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

AntiWindup = Literal["back_calculation", "conditional", "none"]
ANTI_WINDUP_METHODS = ("back_calculation", "conditional", "none")


@dataclass(frozen=True)
class Limits:
    """The daemon's own command limits and anti-windup choice."""

    upper: float
    lower: float
    rate_per_s: float | None = None
    anti_windup: AntiWindup = "back_calculation"
    tracking_gain: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.upper) and math.isfinite(self.lower)):
            raise ValueError("limits must be finite")
        if not self.lower < self.upper:
            raise ValueError(f"lower ({self.lower}) must be < upper ({self.upper})")
        if self.rate_per_s is not None and not self.rate_per_s > 0:
            raise ValueError(f"rate_per_s must be > 0 or None, got {self.rate_per_s}")
        if self.anti_windup not in ANTI_WINDUP_METHODS:
            raise ValueError(
                f"anti_windup must be one of {ANTI_WINDUP_METHODS}, got {self.anti_windup!r}"
            )
        if self.tracking_gain is not None and not self.tracking_gain >= 0:
            raise ValueError(f"tracking_gain must be >= 0 or None, got {self.tracking_gain}")

    @classmethod
    def symmetric(cls, limit: float, **kw) -> Limits:
        return cls(upper=limit, lower=-limit, **kw)

    def clamp(self, u: float) -> float:
        return self.upper if u > self.upper else self.lower if u < self.lower else u
