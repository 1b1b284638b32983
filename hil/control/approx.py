"""Rational approximations of s^a, their discretisation, and frequency-response errors.

- :func:`oustaloup`: Oustaloup's recursive approximation, 2N+1 zero/pole pairs over
  [wb, wh], gain wh^a (Oustaloup, Levron, Mathieu & Nanot, IEEE TCAS-I 47(1), 2000).
- :func:`crone1`: the first-generation CRONE form that Dulf, Şuşcă & Kovács used: n
  zero/pole pairs over [wb, wh] with the recursive ratios alpha = (wh/wb)^(|a|/n) and
  eta = (wh/wb)^((1-|a|)/n), first corner wb*sqrt(eta), gain set for unit magnitude at
  1 rad/s (their second-order approximant is this with n = 2 over [0.3, 30], not
  Oustaloup's 2N+1 formula, which always gives odd orders; see docs/papers.md,
  "The second-order approximant is CRONE, not Oustaloup").
- :func:`discretise`: Tustin (optional prewarp) or zero-order hold at period T, as
  second-order sections; :class:`SosFilter` runs them one sample at a time with
  preallocated state (the operator interface of :mod:`hil.control.fractional`).
- :func:`approximation_error`: max magnitude (dB) and phase (deg) error against the exact
  (j w)^a over a band, and the DC gain.

All continuous forms are :class:`Zpk` with zeros/poles in rad/s (left half plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Zpk:
    """A continuous transfer function k * prod(s - z) / prod(s - p)."""

    zeros: np.ndarray
    poles: np.ndarray
    gain: float

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        """(num, den) in descending powers of s, real."""
        num = np.real(np.poly(self.zeros)) * self.gain
        den = np.real(np.poly(self.poles))
        return num, den

    def response(self, w: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(w, dtype=float)
        out = np.full(s.shape, complex(self.gain))
        for z in self.zeros:
            out = out * (s - z)
        for p in self.poles:
            out = out / (s - p)
        return out

    @property
    def dc_gain(self) -> float:
        if np.any(np.abs(self.poles) == 0):
            return math.inf
        return float(np.real(self.response(np.array([0.0]))[0]))

    def scaled(self, k: float) -> Zpk:
        return Zpk(self.zeros, self.poles, self.gain * k)


def _check_band(a: float, wb: float, wh: float) -> None:
    if not (0 < wb < wh) or not math.isfinite(wh):
        raise ValueError(f"band must satisfy 0 < wb < wh, got [{wb}, {wh}]")
    if not (-1.0 < a < 1.0):
        raise ValueError(
            f"a rational approximation of s^a here needs -1 < a < 1, got a = {a} "
            "(for a fractional integral of order > 1 use the split form)"
        )


def oustaloup(a: float, wb: float, wh: float, n: int) -> Zpk:
    """Oustaloup's approximation of s^a: 2n+1 zero/pole pairs over [wb, wh], gain wh^a."""
    _check_band(a, wb, wh)
    if n < 1:
        raise ValueError(f"Oustaloup order N must be >= 1, got {n}")
    k = np.arange(-n, n + 1)
    ratio = wh / wb
    m = 2 * n + 1
    wz = wb * ratio ** ((k + n + 0.5 * (1 - a)) / m)
    wp = wb * ratio ** ((k + n + 0.5 * (1 + a)) / m)
    return Zpk(-wz, -wp, wh**a)


def crone1(a: float, wb: float, wh: float, n: int) -> Zpk:
    """First-generation CRONE approximation of s^a: n zero/pole pairs, |G(j1)| = 1."""
    _check_band(a, wb, wh)
    if n < 1:
        raise ValueError(f"CRONE order n must be >= 1, got {n}")
    nu = abs(a)
    ratio = wh / wb
    alpha = ratio ** (nu / n)
    eta = ratio ** ((1.0 - nu) / n)
    lo, hi = [], []  # lo: the corner of each cell, hi: alpha times it
    w = wb * math.sqrt(eta)
    for _ in range(n):
        lo.append(w)
        hi.append(alpha * w)
        w = eta * alpha * w
    lo_, hi_ = -np.array(lo), -np.array(hi)
    # s^nu: zeros at the low corners, poles at the high ones; s^-nu: the other way round
    z, p = (lo_, hi_) if a >= 0 else (hi_, lo_)
    g = Zpk(z, p, 1.0)
    return g.scaled(1.0 / abs(g.response(np.array([1.0]))[0]))


def fopi_rational(kp: float, ki: float, g: Zpk) -> tuple[np.ndarray, np.ndarray]:
    """num/den of Kp + Ki * G(s) (descending powers of s)."""
    num_g, den = g.tf()
    num = np.polyadd(kp * den, ki * num_g)
    return num, den


# -- discretisation ---------------------------------------------------------------------


def discretise(
    g: Zpk, period: float, method: str = "tustin", prewarp: float | None = None
) -> np.ndarray:
    """Second-order sections (scipy layout [b0 b1 b2 1 a1 a2]) of ``g`` at period T."""
    from scipy import signal  # design only: running a designed filter needs numpy alone

    if period <= 0:
        raise ValueError(f"period must be > 0, got {period}")
    if method == "tustin":
        fs = 1.0 / period
        if prewarp:
            if not (0 < prewarp * period < math.pi):
                raise ValueError(
                    f"prewarp frequency must be in (0, pi/T) = (0, {math.pi / period:.4g}) rad/s"
                )
            fs = prewarp / (2.0 * math.tan(prewarp * period / 2.0))
        zd, pd, kd = signal.bilinear_zpk(g.zeros, g.poles, g.gain, fs)
    elif method == "zoh":
        zd, pd, kd = _zoh_zpk(g, period)
    else:
        raise ValueError(f"discretisation must be 'tustin' or 'zoh', got {method!r}")
    return signal.zpk2sos(zd, pd, kd, pairing="nearest")


def _zoh_zpk(g: Zpk, period: float) -> tuple[np.ndarray, np.ndarray, float]:
    """ZOH without polynomials: the poles and zeros cluster near z = 1 (e.g. 0.9997 ..
    0.97 at T = 1 ms), where roots of expanded polynomials lose the DC gain (an Oustaloup
    N = 2 came out 11 % off). Instead: a cascade of first-order sections
    (s - z)/(s - p) = 1 + (p - z)/(s - p) as a bidiagonal state space, its exact ZOH, the
    discrete zeros as generalised eigenvalues of the Rosenbrock pencil, poles exp(p T), and
    the gain that keeps the continuous DC gain (ZOH preserves it)."""
    from scipy import linalg, signal

    zs, ps = np.asarray(g.zeros), np.asarray(g.poles)
    if zs.size != ps.size or np.any(np.iscomplex(zs)) or np.any(np.iscomplex(ps)):
        raise ValueError("ZOH here handles biproper approximants with real zeros and poles")
    zs, ps = np.real(zs), np.real(ps)
    n = ps.size
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((1, n))
    # section i: x_i' = p_i x_i + v_i, out_i = (p_i - z_i) x_i + v_i, v_{i+1} = out_i
    for i in range(n):
        a[i, i] = ps[i]
        for j in range(i):  # v_i = u + sum_{j<i} (p_j - z_j) x_j
            a[i, j] = ps[j] - zs[j]
        b[i, 0] = 1.0
    c[0, :] = ps - zs
    d = np.array([[1.0]])
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), period, method="zoh")
    pencil_a = np.block([[ad, bd], [cd, dd]])
    pencil_b = np.block([[np.eye(n), np.zeros((n, 1))], [np.zeros((1, n)), np.zeros((1, 1))]])
    zd = linalg.eigvals(pencil_a, pencil_b)
    zd = np.real_if_close(zd[np.isfinite(zd)], tol=1e6)
    pd = np.exp(ps * period)
    dc = g.dc_gain
    kd = dc * float(np.real(np.prod(1.0 - pd) / np.prod(1.0 - zd)))
    return zd, pd, kd


class SosFilter:
    """Second-order sections run one sample at a time (transposed direct form II).

    Same interface as the fractional operators: ``step``, ``feedthrough``, ``prime`` (the
    steady state for a constant input; needs a finite DC gain), ``primed_gain``, ``reset``.
    Pure Python floats: a few sections cost well under a microsecond each.
    """

    __slots__ = ("_sec", "_z", "_n", "feedthrough", "primed_gain", "sos")

    def __init__(self, sos: np.ndarray):
        sos = np.atleast_2d(np.asarray(sos, dtype=float))
        self.sos = sos
        sec = []
        for b0, b1, b2, a0, a1, a2 in sos:
            sec.append((b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0))
        self._sec = tuple(sec)
        self._n = len(sec)
        self._z = [0.0] * (2 * self._n)
        self.feedthrough = float(np.prod([s[0] for s in sec]))
        den = [1.0 + s[3] + s[4] for s in sec]
        if any(abs(d) < 1e-14 for d in den):
            self.primed_gain = math.inf
        else:
            self.primed_gain = float(
                np.prod([(s[0] + s[1] + s[2]) / d for s, d in zip(sec, den, strict=True)])
            )

    def reset(self) -> None:
        self._z[:] = [0.0] * (2 * self._n)

    def prime(self, x: float) -> None:
        """The steady state of a constant input ``x``."""
        z = self._z
        for i, (b0, b1, b2, a1, a2) in enumerate(self._sec):
            d = 1.0 + a1 + a2
            y = (b0 + b1 + b2) / d * x
            z[2 * i] = y - b0 * x
            z[2 * i + 1] = b2 * x - a2 * y
            x = y

    def step(self, x: float) -> float:
        z = self._z
        i = 0
        for b0, b1, b2, a1, a2 in self._sec:
            y = b0 * x + z[i]
            z[i] = b1 * x - a1 * y + z[i + 1]
            z[i + 1] = b2 * x - a2 * y
            x = y
            i += 2
        return x


# -- frequency responses and errors ------------------------------------------------------


def exact_response(a: float, w: np.ndarray) -> np.ndarray:
    """(j w)^a, principal branch: magnitude w^a, phase a*90 deg."""
    w = np.asarray(w, dtype=float)
    return w**a * np.exp(1j * a * math.pi / 2)


def sos_response(sos: np.ndarray, w: np.ndarray, period: float) -> np.ndarray:
    """Discrete response at z = exp(j w T)."""
    from scipy import signal

    _, h = signal.sosfreqz(sos, worN=np.asarray(w, dtype=float) * period)
    return h


def gl_response(a: float, w: np.ndarray, period: float, memory: int) -> np.ndarray:
    """T^-a sum_{j<=L} c_j exp(-j w T j): the short-memory GL operator's response."""
    from hil.control.fractional import gl_coefficients

    return fir_response(gl_coefficients(a, memory) * period ** (-a), w, period)


def impulse_response(op, n: int) -> np.ndarray:
    """The first n samples of a streaming operator's response to a unit impulse (from rest)."""
    op.reset()
    h = np.empty(n)
    h[0] = op.step(1.0)
    for i in range(1, n):
        h[i] = op.step(0.0)
    op.reset()
    return h


def fir_response(h: np.ndarray, w: np.ndarray, period: float) -> np.ndarray:
    """sum_j h_j exp(-j w T j): the response of an impulse response at z = exp(j w T)."""
    zinv = np.exp(-1j * np.outer(np.asarray(w, dtype=float) * period, np.arange(h.size)))
    return zinv @ h


@dataclass(frozen=True)
class ApproxError:
    """How far an approximation of s^a is from it over a band."""

    band_rad_s: tuple[float, float]
    max_mag_db: float
    max_phase_deg: float
    dc_gain: float

    def line(self) -> str:
        wb, wh = self.band_rad_s
        return (
            f"over [{wb:g}, {wh:g}] rad/s: max |magnitude error| {self.max_mag_db:.3f} dB, "
            f"max |phase error| {self.max_phase_deg:.3f} deg; DC gain {self.dc_gain:.6g}"
        )


def approximation_error(a: float, h: np.ndarray, w: np.ndarray, dc_gain: float) -> ApproxError:
    """Errors of the response ``h`` (sampled at ``w``) against (j w)^a."""
    w = np.asarray(w, dtype=float)
    ex = exact_response(a, w)
    ratio = h / ex
    mag = 20 * np.log10(np.abs(ratio))
    ph = np.degrees(np.angle(ratio))
    return ApproxError(
        (float(w[0]), float(w[-1])),
        float(np.max(np.abs(mag))),
        float(np.max(np.abs(ph))),
        float(dc_gain),
    )


def band_grid(wb: float, wh: float, n: int = 400) -> np.ndarray:
    return np.geomspace(wb, wh, n)
