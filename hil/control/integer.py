"""Integer PI and PID through the same law interface as the fractional ones.

- PI: u = Kp*e + Ki/s*e (Kessler's optimum magnitude PI is Kp = 0, Ki = 1/Ti);
- PID: set-point-I (P and D on the measurement, Ma & Hori Fig. 6) or error weighting;
  the derivative is the backward difference (y_n - y_{n-1})/T, i.e. GL D^1 with L = 1.
"""

from __future__ import annotations

from hil.control.base import IntegralLaw
from hil.control.fractional import GLOperator


def make_pi(kp: float, ki: float, period: float) -> IntegralLaw:
    return IntegralLaw(kp, ki, 0.0, period, p_on_error=True)


def make_pid(
    kp: float, ki: float, kd: float, period: float, *, setpoint_weighting: str = "set_point_i"
) -> IntegralLaw:
    if setpoint_weighting not in ("set_point_i", "error"):
        raise ValueError(
            f"setpoint_weighting must be 'set_point_i' or 'error', got {setpoint_weighting!r}"
        )
    on_e = setpoint_weighting == "error"
    return IntegralLaw(
        kp, ki, kd, period, deriv=GLOperator(1.0, period, 1), p_on_error=on_e, d_on_error=on_e
    )
