"""Set-point-I PID^k of Ma & Hori (Fig. 6): integral on the error, P and D^k on the measurement.

    u = Ki/s * (r - y) - Kp * y - Kd * D^k y

D^k is the Grünwald-Letnikov operator with the short memory principle (L samples,
eqs. 15-17), or its constant-cost form for long memories. With k = 1 and L >= 1 the GL
weights are (1, -1, 0, ...), so D^1 is the backward difference and the law is the plain
set-point-I PID (:func:`hil.control.integer.make_pid`).
"""

from __future__ import annotations

from hil.control.base import IntegralLaw
from hil.control.fractional import ConstantCostOperator, GLOperator

REALISATIONS = ("short_memory_gl", "constant_cost")


def make_pidk(
    kp: float,
    ki: float,
    kd: float,
    k: float,
    period: float,
    *,
    memory: int | None = 100,
    realisation: str = "short_memory_gl",
) -> IntegralLaw:
    """The PID^k law (P and D^k on the measurement, I on the error)."""
    if realisation == "short_memory_gl":
        deriv = GLOperator(k, period, memory)
    elif realisation == "constant_cost":
        deriv = ConstantCostOperator(k, period, memory)
    else:
        raise ValueError(f"realisation must be one of {REALISATIONS}, got {realisation!r}")
    return IntegralLaw(kp, ki, kd, period, deriv=deriv)
