"""Excitation commands: one value per control period, within limits around an operating point.

Every signal starts at the operating point ``u0`` (the rig rises to it from rest during
``settle_s``) and stays inside ``[u0 - amplitude, u0 + amplitude]``, which must lie inside
the command limits ``[lower, upper]``: a request outside is an :class:`ExcitationError`
naming the value and the allowed range, never a clipped signal.

- step: ``u0``, ``u0 + amplitude`` from 1/4 of the run, back to ``u0`` at 3/4 (both edges,
  so a held-out tail still holds a transient);
- chirp: ``u0 + amplitude sin(phi(t))`` with a logarithmic sweep f0 -> f1 (scipy.signal.chirp:
  f(t) = f0 (f1/f0)^(t/t1));
- PRBS: a maximum-length sequence (scipy.signal.max_len_seq, period 2^n - 1 bits, flat
  spectrum up to about 0.44 / bit time) of ``u0 +- amplitude``, each bit held ``bit_cycles``.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.signal


class ExcitationError(ValueError):
    """An excitation that would leave the limits or has no samples: names what and why."""


def _cycles(duration_s: float, period_s: float) -> int:
    if not (math.isfinite(duration_s) and duration_s > 0 and period_s > 0):
        raise ExcitationError(f"duration {duration_s} s must be > 0 and finite")
    return max(1, round(duration_s / period_s))


def check_band(u0: float, amplitude: float, lower: float, upper: float) -> None:
    """``u0 +- amplitude`` inside ``[lower, upper]``, amplitude > 0, or ExcitationError."""
    if not (math.isfinite(u0) and math.isfinite(amplitude) and amplitude > 0):
        raise ExcitationError(f"amplitude {amplitude} must be > 0 and finite (offset {u0})")
    if u0 - amplitude < lower or u0 + amplitude > upper:
        raise ExcitationError(
            f"offset {u0:g} +- amplitude {amplitude:g} = [{u0 - amplitude:g}, {u0 + amplitude:g}] "
            f"leaves the command limits [{lower:g}, {upper:g}]"
        )


def _with_settle(signal: np.ndarray, u0: float, settle_s: float, period_s: float) -> np.ndarray:
    n_settle = round(settle_s / period_s) if settle_s > 0 else 0
    return np.concatenate([np.full(n_settle, u0), signal])


def step_signal(
    duration_s: float, period_s: float, *, u0: float, amplitude: float, lower: float, upper: float
) -> np.ndarray:
    """``u0``, then ``u0 + amplitude`` over the middle half of the run, then ``u0``."""
    check_band(u0, amplitude, lower, upper)
    n = _cycles(duration_s, period_s)
    u = np.full(n, float(u0))
    u[n // 4 : (3 * n) // 4] += amplitude
    return u


def chirp_signal(
    duration_s: float,
    period_s: float,
    *,
    u0: float,
    amplitude: float,
    lower: float,
    upper: float,
    f0_hz: float,
    f1_hz: float,
    settle_s: float = 0.0,
) -> np.ndarray:
    """``u0 + amplitude sin`` of a logarithmic sweep f0 -> f1 Hz over ``duration_s``
    (after ``settle_s`` at ``u0``); f1 must stay below Nyquist, 1 / (2 period)."""
    check_band(u0, amplitude, lower, upper)
    nyquist = 0.5 / period_s
    if not 0 < f0_hz < f1_hz < nyquist:
        raise ExcitationError(
            f"chirp band {f0_hz:g}..{f1_hz:g} Hz must satisfy 0 < f0 < f1 < {nyquist:g} Hz (Nyquist)"
        )
    n = _cycles(duration_s, period_s)
    t = np.arange(n) * period_s
    s = scipy.signal.chirp(t, f0_hz, t[-1] if n > 1 else period_s, f1_hz, "logarithmic", phi=-90)
    return _with_settle(u0 + amplitude * s, u0, settle_s, period_s)


def prbs_signal(
    duration_s: float,
    period_s: float,
    *,
    u0: float,
    amplitude: float,
    lower: float,
    upper: float,
    bit_cycles: int = 1,
    order: int = 10,
    settle_s: float = 0.0,
) -> np.ndarray:
    """``u0 +- amplitude`` following a maximum-length sequence of ``order`` bits (repeated
    to fill ``duration_s``), each bit held ``bit_cycles`` periods (after ``settle_s``)."""
    check_band(u0, amplitude, lower, upper)
    if not (isinstance(bit_cycles, int) and bit_cycles >= 1):
        raise ExcitationError(f"bit_cycles {bit_cycles!r} must be an integer >= 1")
    if not 2 <= order <= 24:
        raise ExcitationError(f"PRBS order {order} must be 2..24")
    n = _cycles(duration_s, period_s)
    seq, _ = scipy.signal.max_len_seq(order)
    bits = np.repeat(2.0 * seq - 1.0, bit_cycles)
    reps = -(-n // bits.size)
    s = np.tile(bits, reps)[:n]
    return _with_settle(u0 + amplitude * s, u0, settle_s, period_s)
