"""First order with delay, k e^(-s L) / (T s + 1), fitted to a sampled speed response.

The measurement model is the rig's, exactly: the command u_n of cycle n is held
(zero-order hold) from t_n + L to t_(n+1) + L, and the speed of cycle n is the encoder's
count difference over the last period, the mean of w over [t_(n-1), t_n]. With
L = (m + e) T (m whole periods, 0 <= e < 1), period j = [jT, (j+1)T) sees p_j = u_(j-m-1)
for e T, then q_j = u_(j-m). Integrating w' = (k u - w) / T_c exactly over the two pieces,
with a = exp(-T/T_c) and a1 = exp(-(1-e) T/T_c):

    w_(j+1) = a w_j + k (1 - exp(-e T/T_c)) a1 p_j + k (1 - a1) q_j
    mean_j(w) = k (e p_j + (1 - e) q_j) - (T_c / T) (w_(j+1) - w_j)

(the second is the integral of the ODE over the period divided by T), and y_n = mean_(n-1).

The fit is output error: minimise sum (y_n - y_hat_n(k, T_c, L))^2 over all three by
scipy.optimize.least_squares (trust region reflective, bounds k > 0, T_c > 0,
0 <= L <= max_delay_s), started from the best first-order ARX fit
y_n = a y_(n-1) + b u_(n-1-m) over whole delays m (linear least squares). The 95 %
intervals are +-1.96 sigma from cov = s^2 (J^T J)^-1, J the residuals' Jacobian at the
optimum and s^2 = RSS / (N - 3) (Ljung, System Identification, 2nd ed., eq. 9.18).
They assume white residuals; the encoder's quantisation makes them a difference of
nearly white errors (negatively correlated), so the intervals are on the wide side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.signal

#: the 95 % two-sided normal quantile
Z95 = 1.959963984540054


@dataclass(frozen=True)
class FirstOrderFit:
    """k e^(-s L)/(T s + 1): estimates, their 95 % half-widths, the residuals' RMS."""

    gain: float
    tau_s: float
    delay_s: float
    gain_ci95: float
    tau_ci95_s: float
    delay_ci95_s: float
    residual_rms: float
    samples: int
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "gain": self.gain,
            "gain_ci95": self.gain_ci95,
            "tau_s": self.tau_s,
            "tau_ci95_s": self.tau_ci95_s,
            "delay_s": self.delay_s,
            "delay_ci95_s": self.delay_ci95_s,
            "residual_rms": self.residual_rms,
            "samples": self.samples,
        }


def simulate_first_order(
    u: np.ndarray, period_s: float, gain: float, tau_s: float, delay_s: float
) -> np.ndarray:
    """The measured speed y_n (mean over the last period) from rest for commands ``u``."""
    u = np.asarray(u, dtype=float)
    n = u.size
    m = int(math.floor(delay_s / period_s + 1e-12))
    e = delay_s / period_s - m
    q = np.zeros(n)
    p = np.zeros(n)
    if m < n:
        q[m:] = u[: n - m]
    if m + 1 < n:
        p[m + 1 :] = u[: n - m - 1]
    a = math.exp(-period_s / tau_s)
    a1 = math.exp(-(1.0 - e) * period_s / tau_s)
    v = gain * (1.0 - math.exp(-e * period_s / tau_s)) * a1 * p + gain * (1.0 - a1) * q
    w_next = scipy.signal.lfilter([1.0], [1.0, -a], v)  # w_(j+1)
    w = np.concatenate([[0.0], w_next[:-1]])  # w_j
    mean = gain * (e * p + (1.0 - e) * q) - (tau_s / period_s) * (w_next - w)
    return np.concatenate([[0.0], mean[:-1]])


def _arx_start(u: np.ndarray, y: np.ndarray, period_s: float, max_m: int) -> tuple:
    """(k, T_c, L) of the best first-order ARX y_n = a y_(n-1) + b u_(n-1-m)."""
    best = None
    for m in range(0, max_m + 1):
        if m + 2 >= y.size:
            break
        target = y[m + 2 :]
        reg = np.column_stack([y[m + 1 : -1], u[: y.size - m - 2]])
        coef, *_ = np.linalg.lstsq(reg, target, rcond=None)
        rss = float(np.sum((target - reg @ coef) ** 2))
        if best is None or rss < best[0]:
            best = (rss, m, coef)
    if best is None:
        raise ValueError(f"too few samples ({y.size}) to fit a first order")
    _, m, (a, b) = best
    a = min(max(a, 1e-6), 1.0 - 1e-9)
    tau = -period_s / math.log(a)
    return b / (1.0 - a), tau, (m + 0.5) * period_s


def fit_first_order(
    u: np.ndarray,
    y: np.ndarray,
    period_s: float,
    *,
    max_delay_s: float = 0.05,
    fit_slice: slice | None = None,
) -> FirstOrderFit:
    """Output-error fit of k e^(-s L)/(T s + 1) to speeds ``y`` for commands ``u`` (both from
    rest, one per period); only the samples in ``fit_slice`` count (the rest is held out)."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f"u {u.shape} and y {y.shape} must be equal 1-D shapes")
    sl = fit_slice or slice(0, y.size)
    idx = np.arange(y.size)[sl]
    if idx.size < 10:
        raise ValueError(f"{idx.size} samples to fit: at least 10 needed")
    max_m = max(0, int(max_delay_s / period_s))
    k0, tau0, l0 = _arx_start(u[: idx[-1] + 1], y[: idx[-1] + 1], period_s, max_m)
    if not (math.isfinite(k0) and k0 > 0):
        k0 = float(np.max(np.abs(y)) / max(np.max(np.abs(u)), 1e-12)) or 1.0
    tau0 = min(max(tau0, period_s / 10), 1e3)
    scale = np.array([abs(k0), tau0, period_s])

    def residual(x: np.ndarray) -> np.ndarray:
        k, tau, lag = x * scale
        return (simulate_first_order(u, period_s, k, tau, lag)[sl] - y[sl]) / abs(k0)

    lo = np.array([1e-9, period_s / 100, 0.0]) / scale
    hi = np.array([np.inf, 1e4, max(max_delay_s, period_s)]) / scale
    best = None
    for lag in {l0 - period_s, l0, l0 + period_s}:  # the delay's cost has a kink per period
        lag = min(max(lag, 0.0), max(max_delay_s, period_s))
        x0 = np.clip(np.array([k0, tau0, lag]) / scale, lo, hi)
        r = scipy.optimize.least_squares(residual, x0, bounds=(lo, hi), x_scale=1.0)
        if best is None or r.cost < best.cost:
            best = r
    return _with_intervals(best, scale, abs(k0), idx.size)


def _with_intervals(r, scale: np.ndarray, y_scale: float, n: int) -> FirstOrderFit:
    """Estimates and 95 % half-widths from the Jacobian at the optimum."""
    k, tau, lag = r.x * scale
    rss = float(np.sum(r.fun**2)) * y_scale**2
    s2 = rss / max(n - 3, 1)
    jac = r.jac * y_scale / scale  # d residual (speed units) / d parameter (its units)
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
        half = Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        half = np.full(3, math.inf)
    return FirstOrderFit(
        gain=float(k),
        tau_s=float(tau),
        delay_s=float(lag),
        gain_ci95=float(half[0]),
        tau_ci95_s=float(half[1]),
        delay_ci95_s=float(half[2]),
        residual_rms=math.sqrt(rss / n),
        samples=n,
    )
