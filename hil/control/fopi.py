"""FO-PI of Dulf, Şuşcă & Kovács: C(s) = Kp + Ki / s^alpha, with a choice of realisation.

Realisations of the fractional operator (``realisation``):

- ``crone1``: first-generation CRONE IIR (n zero/pole pairs over a band), discretised;
- ``oustaloup``: Oustaloup's 2N+1 IIR over a band, discretised;
- ``gl``: Grünwald-Letnikov, short memory L (or full);
- ``constant_cost``: the sum-of-exponentials form of GL (cost per step independent of L).

Every band-limited or short-memory realisation of s^-alpha has a finite DC gain, so the
non-split form loses integral action: with the paper's approximant (DC gain 0.14736) on
194/(0.06025 s + 1) the loop gain at DC is 28.59 and 3.4 % steady-state error remains
(the paper's 4.1 % reference offset cancels it). The **split** form (default)

    Ki / s^alpha = Ki * s^(1-alpha) * (1/s),   error -> s^(1-alpha) -> true integrator

keeps the realisation for the small-order s^(1-alpha) only and ends in an integer
integrator whose state is the I term, so the steady-state error is zero and the integer
anti-windup applies (:class:`~hil.control.base.IntegralLaw`).
"""

from __future__ import annotations

import math

import numpy as np

from hil.control import approx
from hil.control.base import IntegralLaw
from hil.control.fractional import ConstantCostOperator, GLOperator

REALISATIONS = ("crone1", "oustaloup", "gl", "constant_cost")


def make_operator(
    a: float,
    period: float,
    realisation: str,
    *,
    memory: int | None = 10000,
    approx_order: int = 2,
    band: tuple[float, float] = (0.3, 30.0),
    discretisation: str = "tustin",
    prewarp: float | None = None,
):
    """A streaming realisation of s^a at period T (any of :data:`REALISATIONS`)."""
    if realisation == "gl":
        return GLOperator(a, period, memory)
    if realisation == "constant_cost":
        return ConstantCostOperator(a, period, memory)
    if realisation in ("crone1", "oustaloup"):
        wb, wh = band
        g = (approx.crone1 if realisation == "crone1" else approx.oustaloup)(
            a, wb, wh, approx_order
        )
        return approx.SosFilter(approx.discretise(g, period, discretisation, prewarp))
    raise ValueError(f"realisation must be one of {REALISATIONS}, got {realisation!r}")


class FopiDirectLaw:
    """Non-split FO-PI: u = Kp*e + F(Ki*e + c), F a realisation of s^-alpha.

    ``c`` is the anti-windup input: back-calculation feeds Kt*(u_clamped - u_unlimited) of
    the previous step (F has feedthrough, so the current excess is known only after its
    output); conditional integration (and a rate or drive limit) feeds 0 instead of Ki*e
    while the previous step was limited in the direction Ki*e pushes. ``integral`` is F's
    output, the I term.
    """

    __slots__ = ("kp", "ki", "op", "integral", "_method", "_kt", "_corr", "_sat_prev")

    def __init__(self, kp: float, ki: float, op):
        self.kp = float(kp)
        self.ki = float(ki)
        self.op = op
        self.integral = 0.0
        self._corr = 0.0
        self._sat_prev = 0
        self.set_anti_windup("back_calculation", None)

    def set_anti_windup(self, method: str, tracking_gain: float | None) -> None:
        self._method = method
        self._kt = 1.0 / self.op.feedthrough if tracking_gain is None else tracking_gain

    def reset(self) -> None:
        self.op.reset()
        self.integral = 0.0
        self._corr = 0.0
        self._sat_prev = 0

    def output(self, r: float, y: float) -> float:
        e = r - y
        v = self.ki * e
        # _sat_prev is set by conditional integration, and by a rate or drive limit under
        # back-calculation (commit): both freeze what pushes further into the limit
        if self._sat_prev != 0 and (v > 0) == (self._sat_prev > 0):
            v = 0.0
        self.integral = self.op.step(v + self._corr)
        return self.kp * e + self.integral

    def commit(self, excess: float, sat_dir: int) -> None:
        method = self._method
        if method == "back_calculation" and excess != 0.0:
            self._corr = self._kt * excess
            self._sat_prev = 0
        elif method == "none":
            self._corr = 0.0
            self._sat_prev = 0
        else:  # conditional, or a rate/drive limit under back-calculation
            self._corr = 0.0
            self._sat_prev = sat_dir

    def initialise(self, u: float, r: float, y: float) -> None:
        e = r - y
        target = u - self.kp * e
        # history constant at c, then the next input v = Ki e: the output is
        # g c + d0 (v - c) (g: primed gain, d0: feedthrough); choose c so that it is target
        g, d0 = self.op.primed_gain, self.op.feedthrough
        v = self.ki * e
        c = (target - d0 * v) / (g - d0) if abs(g - d0) > 1e-12 * abs(g) else target / g
        self.op.prime(c)
        self.integral = target
        self._corr = 0.0
        self._sat_prev = 0


def make_fopi(
    kp: float,
    ki: float,
    alpha: float,
    period: float,
    *,
    realisation: str = "crone1",
    split: bool = True,
    approx_order: int = 2,
    band: tuple[float, float] = (0.3, 30.0),
    discretisation: str = "tustin",
    prewarp: float | None = None,
    memory: int | None = 10000,
):
    """The FO-PI law for the given realisation, split (default) or not."""
    kw = dict(
        memory=memory,
        approx_order=approx_order,
        band=band,
        discretisation=discretisation,
        prewarp=prewarp,
    )
    if split:
        op = make_operator(1.0 - alpha, period, realisation, **kw)
        return IntegralLaw(kp, ki, 0.0, period, pre=op, p_on_error=True)
    op = make_operator(-alpha, period, realisation, **kw)
    return FopiDirectLaw(kp, ki, op)


#: frequencies per ripple period of an FIR realisation's error (its response is a
#: trigonometric polynomial in w T: a ripple of period 2 pi / (N T) for N taps); the grid
#: only brackets each ripple's peak, refinement finds it
FIR_POINTS_PER_RIPPLE = 8
#: local maxima of the sampled error refined per realisation (the largest first)
REFINED_PEAKS = 24


def _error_db_deg(a: float, h: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|magnitude error| (dB) and |phase error| (deg) of ``h`` against (j w)^a."""
    ratio = h / approx.exact_response(a, w)
    return np.abs(20 * np.log10(np.abs(ratio))), np.abs(np.degrees(np.angle(ratio)))


def _refine_peaks(a: float, response, w: np.ndarray, err: np.ndarray, pick) -> list[float]:
    """Frequencies of the error's peaks: each of the largest local maxima of ``err`` on the
    grid ``w`` refined by a bounded scalar search between its neighbours (``pick`` selects
    the magnitude or the phase error of :func:`_error_db_deg`)."""
    from scipy.optimize import minimize_scalar

    n = w.size
    left = np.r_[-np.inf, err[:-1]]
    right = np.r_[err[1:], -np.inf]
    peaks = np.nonzero((err >= left) & (err >= right))[0]
    peaks = peaks[np.argsort(err[peaks])[::-1][:REFINED_PEAKS]]
    out = []
    for i in peaks:
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, n - 1)]
        if hi <= lo:
            continue

        def neg(x: float) -> float:
            x_arr = np.array([x])
            return -float(pick(_error_db_deg(a, response(x_arr), x_arr))[0])

        res = minimize_scalar(neg, bounds=(lo, hi), method="bounded", options={"xatol": 1e-9 * hi})
        out.append(float(res.x))
    return out


def peak_error(
    a: float, response, band: tuple[float, float], grid: np.ndarray, dc_gain: float
) -> approx.ApproxError:
    """The error of ``response(w)`` against (j w)^a over ``band``, its peaks found by
    refinement: the grid's local maxima (magnitude and phase) searched between their
    neighbours, so a ripple finer than the grid is not missed between two samples."""
    wb, wh = band
    w = np.unique(np.clip(np.r_[wb, grid, wh], wb, wh))
    h = response(w)
    mag, ph = _error_db_deg(a, h, w)
    extra = _refine_peaks(a, response, w, mag, lambda e: e[0])
    extra += _refine_peaks(a, response, w, ph, lambda e: e[1])
    w_all = np.unique(np.r_[w, extra])
    return approx.approximation_error(a, response(w_all), w_all, dc_gain)


def fir_grid(h: np.ndarray, band: tuple[float, float], period: float, n_freq: int) -> np.ndarray:
    """A grid over ``band`` fine enough for an FIR response of ``h``: :data:`FIR_POINTS_PER_RIPPLE`
    points per ripple period 2 pi / (N T), plus ``n_freq`` log-spaced points."""
    wb, wh = band
    step = 2 * math.pi / (h.size * period) / FIR_POINTS_PER_RIPPLE
    return np.r_[approx.band_grid(wb, wh, n_freq), np.arange(wb, wh, step)]


def compare_realisations(
    a: float,
    period: float,
    *,
    band: tuple[float, float] = (0.3, 30.0),
    order: int = 2,
    memory: int = 10000,
    prewarp: float | None = None,
    n_freq: int = 200,
) -> list[tuple[str, approx.ApproxError]]:
    """The error of every realisation of s^a against (j w)^a over ``band``, peaks refined
    (:func:`peak_error`: a fixed grid misses the GL ripple's peaks).

    Continuous CRONE/Oustaloup, their Tustin and ZOH discretisations at period T, GL with
    memory L and its constant-cost form (the last two from their impulse responses).
    """
    wb, wh = band
    if wh >= math.pi / period:
        raise ValueError(
            f"band must end below the Nyquist frequency pi/T = {math.pi / period:.4g} rad/s"
        )
    w = approx.band_grid(wb, wh, n_freq)
    rows: list[tuple[str, approx.ApproxError]] = []
    for kind, make, n in (("crone1", approx.crone1, order), ("oustaloup", approx.oustaloup, order)):
        g = make(a, wb, wh, n)
        rows.append((f"{kind} n={n} continuous", peak_error(a, g.response, band, w, g.dc_gain)))
        for method in ("tustin", "zoh"):
            sos = approx.discretise(g, period, method, prewarp if method == "tustin" else None)
            f = approx.SosFilter(sos)
            rows.append(
                (
                    f"{kind} n={n} {method}",
                    peak_error(
                        a,
                        lambda x, s=sos: approx.sos_response(s, x, period),
                        band,
                        w,
                        f.primed_gain,
                    ),
                )
            )
    for name, op in (
        (f"gl L/T={memory}", GLOperator(a, period, memory)),
        (f"constant_cost L/T={memory}", ConstantCostOperator(a, period, memory)),
    ):
        h = approx.impulse_response(op, memory + 1)
        grid = fir_grid(h, band, period, n_freq)
        rows.append(
            (
                name,
                peak_error(
                    a, lambda x, h=h: _fir_chunked(h, x, period), band, grid, op.primed_gain
                ),
            )
        )
    return rows


def _fir_chunked(h: np.ndarray, w: np.ndarray, period: float) -> np.ndarray:
    """:func:`approx.fir_response` in chunks of frequencies (bounded memory for long kernels)."""
    chunk = max(1, (1 << 22) // max(h.size, 1))
    return np.concatenate(
        [approx.fir_response(h, w[i : i + chunk], period) for i in range(0, w.size, chunk)]
    )
