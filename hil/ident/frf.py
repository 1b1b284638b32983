"""The frequency response from an excitation run, and the two- or three-inertia model fitted to it.

FRF (:func:`estimate_frf`): Welch-averaged spectra (scipy.signal.csd/welch, Hann window,
50 % overlap, linear detrend per segment) and the H1 estimator

    H1(f) = S_uy(f) / S_uu(f),      gamma^2(f) = |S_uy|^2 / (S_uu S_yy)

(Bendat & Piersol, Random Data, 4th ed., eqs. 9.62 and 9.90): H1 is unbiased by noise on the
output y (the encoder's quantisation), and the coherence gamma^2 in [0, 1] says where the
output is explained linearly by the input (1) or by noise and nonlinearity (backlash) (< 1).

Resonance fit (:func:`fit_resonances`): the speed of the motor driven at the motor is a
collocated chain, so its zeros and poles interlace, z1 < p1 < z2 < p2 (Ma & Hori's
three-inertia rig: two modes; a two-inertia rig: one). The model is

    G(s) = g / (s or (T s + 1)) * prod_i (s^2/wz_i^2 + 2 zz_i s/wz_i + 1)
                                      / (s^2/wp_i^2 + 2 zp_i s/wp_i + 1)
           * ((1 - e^(-sT)) / (sT))^2 * e^(-s d)

the last two factors being the zero-order hold of the command and the one-period mean of
the count-difference speed, with d the loop's delay (aliasing neglected). Starting values
come from the peaks (resonances) and the deepest dips below them (anti-resonances) of
|H1| where the coherence is high (a few choices of peaks, the best fit kept); then scipy.optimize.least_squares fits every parameter
on the complex log error log G - log H1 (log-magnitude and phase), weighted by the coherence,
with every frequency kept inside the band fitted.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.signal

from hil.ident.first_order import Z95


@dataclass(frozen=True)
class FrfEstimate:
    """H1 and the coherence at ``freq_hz`` (one-sided, DC excluded)."""

    freq_hz: np.ndarray
    h: np.ndarray
    coherence: np.ndarray
    segments: int

    @property
    def w_rad_s(self) -> np.ndarray:
        return 2 * np.pi * self.freq_hz


def estimate_frf(u: np.ndarray, y: np.ndarray, period_s: float, nperseg: int = 2048) -> FrfEstimate:
    """H1 = S_uy / S_uu and gamma^2 from command ``u`` and speed ``y`` sampled at 1/period."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f"u {u.shape} and y {y.shape} must be equal 1-D shapes")
    nperseg = min(nperseg, u.size)
    if nperseg < 16:
        raise ValueError(f"{u.size} samples: too few for a frequency response")
    fs = 1.0 / period_s
    kw = {"fs": fs, "nperseg": nperseg, "window": "hann", "detrend": "linear"}
    f, s_uu = scipy.signal.welch(u, **kw)
    _, s_yy = scipy.signal.welch(y, **kw)
    _, s_uy = scipy.signal.csd(u, y, **kw)  # conj(U) Y: the H1 numerator
    keep = (f > 0) & (s_uu > 0)
    h = s_uy[keep] / s_uu[keep]
    coh = np.abs(s_uy[keep]) ** 2 / (s_uu[keep] * s_yy[keep])
    segments = 1 + max(0, (u.size - nperseg) // (nperseg // 2))
    return FrfEstimate(f[keep], h, np.clip(coh, 0.0, 1.0), segments)


@dataclass(frozen=True)
class ResonanceFit:
    """The fitted chain: resonances and anti-resonances (rad/s, ascending) and dampings."""

    resonances_rad_s: tuple[float, ...]
    antiresonances_rad_s: tuple[float, ...]
    resonance_damping: tuple[float, ...]
    antiresonance_damping: tuple[float, ...]
    gain: float
    integrator: bool
    tau_s: float | None
    delay_s: float
    fit_pct: float  #: normalised fit of log H over the band used (complex log error)
    resonances_ci95_rad_s: tuple[float, ...] = ()  #: 95 % half-widths (indicative)
    antiresonances_ci95_rad_s: tuple[float, ...] = ()

    def as_dict(self) -> dict:
        return {
            "resonances_rad_s": list(self.resonances_rad_s),
            "antiresonances_rad_s": list(self.antiresonances_rad_s),
            "resonance_damping": list(self.resonance_damping),
            "antiresonance_damping": list(self.antiresonance_damping),
            "gain": self.gain,
            "integrator": self.integrator,
            "tau_s": self.tau_s,
            "delay_s": self.delay_s,
            "log_frf_fit_pct": self.fit_pct,
            "resonances_ci95_rad_s": list(self.resonances_ci95_rad_s),
            "antiresonances_ci95_rad_s": list(self.antiresonances_ci95_rad_s),
        }


def _model(x: np.ndarray, w: np.ndarray, modes: int, integrator: bool, period_s: float):
    """log G(jw) for the parameter vector x (log-scaled frequencies and gain)."""
    s = 1j * w
    log_g, second = x[0], x[1]
    out = log_g - (np.log(s) if integrator else np.log1p(s * math.exp(second)))
    for i in range(modes):
        wz, zz, wp, zp = np.exp(x[3 + 4 * i : 7 + 4 * i])
        out = out + np.log(s * s / wz**2 + 2 * zz * s / wz + 1)
        out = out - np.log(s * s / wp**2 + 2 * zp * s / wp + 1)
    hold = (1 - np.exp(-s * period_s)) / (s * period_s)
    return out + 2 * np.log(hold) - s * x[2]


def _start_modes(
    frf: FrfEstimate, modes: int, usable: np.ndarray, period_s: float
) -> list[tuple[float, float]]:
    """Candidate (anti-resonance, resonance) pairs in rad/s from the peaks and dips of log |H1|: the
    1/w of the rigid body and the hold's sinc^2 taken out, a 9-bin running median against
    the noise near the anti-resonances, then each choice of ``modes`` among the
    ``modes + 1`` most prominent peaks, with the deepest dip below each (to the previous peak)."""
    w = frf.w_rad_s
    hold = np.abs((1 - np.exp(-1j * w * period_s)) / (1j * w * period_s)) ** 2
    trend = np.log(np.abs(frf.h)) + np.log(w) - np.log(hold)
    trend = scipy.signal.medfilt(trend, 9)
    trend = np.where(usable, trend, np.nan)
    filled = np.where(np.isfinite(trend), trend, np.nanmin(trend))
    peaks, props = scipy.signal.find_peaks(filled, prominence=1.0)
    if peaks.size < modes:
        raise ValueError(
            f"{peaks.size} resonance peak(s) found with coherence, {modes} asked: "
            "excite a wider band or fit fewer modes"
        )
    best = np.sort(peaks[np.argsort(props["prominences"])[::-1][: modes + 1]])
    out = []
    for top in itertools.combinations(best, modes):
        pairs, lo = [], int(np.argmax(usable))
        for p in top:
            dip = lo + int(np.argmin(filled[lo:p])) if p > lo else p
            pairs.append((float(w[dip]), float(w[p])))
            lo = p + 1
        out.append(pairs)
    return out


def fit_resonances(
    frf: FrfEstimate,
    period_s: float,
    *,
    modes: int,
    integrator: bool,
    band_hz: tuple[float, float] | None = None,
    min_coherence: float = 0.6,
    delay_s: float = 0.0,
) -> ResonanceFit:
    """The chain model above fitted to ``frf``: ``modes`` (1: two-inertia, 2: three-inertia)
    resonance/anti-resonance pairs, with a rigid-body integrator or a first-order pole."""
    if modes not in (1, 2):
        raise ValueError(f"modes {modes} must be 1 (two-inertia) or 2 (three-inertia)")
    f = frf.freq_hz
    lo, hi = band_hz or (f[0], f[-1])
    usable = (frf.coherence >= min_coherence) & (f >= lo) & (f <= hi)
    if usable.sum() < 4 * modes + 4:
        raise ValueError(
            f"{int(usable.sum())} frequencies with coherence >= {min_coherence:g} in "
            f"{lo:g}..{hi:g} Hz: too few for {modes} mode(s)"
        )
    usable = _thinned(usable, MAX_FIT_POINTS)
    w = frf.w_rad_s[usable]
    log_h = np.log(frf.h[usable])
    weight = np.sqrt(frf.coherence[usable])

    def residual(x: np.ndarray) -> np.ndarray:
        e = _model(x, w, modes, integrator, period_s) - log_h
        e = e.real + 1j * np.angle(np.exp(1j * e.imag))  # phase error wrapped to +-pi
        return np.concatenate([weight * e.real, weight * e.imag])

    bounds = _bounds(modes, w)
    best = None
    for pairs in _start_modes(frf, modes, usable, period_s):
        x0 = _start_vector(pairs, w, log_h, modes, integrator, period_s, delay_s)
        x0 = np.clip(x0, bounds[0] + 1e-9, bounds[1] - 1e-9)
        r = scipy.optimize.least_squares(residual, x0, bounds=bounds, method="trf")
        if best is None or r.cost < best.cost:
            best = r
    return _resonance_result(best, modes, integrator, log_h, weight)


#: frequencies the parametric fit uses at most (every k-th usable one): cost, not accuracy
MAX_FIT_POINTS = 400


def _thinned(mask: np.ndarray, most: int) -> np.ndarray:
    """``mask`` keeping every k-th True so that at most ``most`` remain."""
    idx = np.flatnonzero(mask)
    step = max(1, -(-idx.size // most))
    out = np.zeros_like(mask)
    out[idx[::step]] = True
    return out


def _bounds(modes: int, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies inside the fitted band (half its low edge to 1.5 x its top), damping
    1e-4..2, delay 0..0.1 s: a fit cannot wander to a mode nothing measured."""
    lo = [-np.inf, -np.inf, 0.0]
    hi = [np.inf, np.inf, 0.1]
    for _ in range(modes):
        lo += [math.log(w[0] / 2), math.log(1e-4)] * 2
        hi += [math.log(w[-1] * 1.5), math.log(2.0)] * 2
    return np.array(lo), np.array(hi)


def _start_vector(pairs, w, log_h, modes, integrator, period_s, delay_s) -> np.ndarray:
    x = np.zeros(3 + 4 * modes)
    x[1] = math.log(1.0 / max(w[0], 1e-3))  # first-order corner below the band
    x[2] = delay_s
    for i, (wz, wp) in enumerate(pairs):
        x[3 + 4 * i : 7 + 4 * i] = np.log([wz, 0.02, wp, 0.02])
    x[0] = 0.0
    x[0] = float(np.median((log_h - _model(x, w, modes, integrator, period_s)).real))
    return x


def _log_sigmas(r) -> np.ndarray:
    """Standard deviations of the fitted (log) parameters, s^2 (J^T J)^-1 as for the first
    order; the FRF's errors are correlated across neighbouring bins (the window), so these
    are indicative only."""
    n, p = r.fun.size, r.x.size
    s2 = 2 * r.cost / max(n - p, 1)
    try:
        cov = s2 * np.linalg.pinv(r.jac.T @ r.jac)
    except np.linalg.LinAlgError:
        return np.full(p, math.inf)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def _resonance_result(r, modes: int, integrator: bool, log_h, weight) -> ResonanceFit:
    x = r.x
    sig = _log_sigmas(r)
    found = [tuple(map(float, np.exp(x[3 + 4 * i : 7 + 4 * i]))) for i in range(modes)]
    half = [
        (found[i][0] * Z95 * sig[3 + 4 * i], found[i][2] * Z95 * sig[5 + 4 * i])
        for i in range(modes)
    ]
    # the product does not pair zeros with poles: each set ascending (they interlace)
    zeros = sorted((m[0], m[1], h[0]) for m, h in zip(found, half, strict=True))
    poles = sorted((m[2], m[3], h[1]) for m, h in zip(found, half, strict=True))
    zs, dz, zh = (tuple(z[j] for z in zeros) for j in range(3))
    ps, dp, ph = (tuple(p[j] for p in poles) for j in range(3))
    spread = np.sqrt(np.sum(weight**2 * np.abs(log_h - np.mean(log_h)) ** 2))
    err = np.sqrt(2 * r.cost)
    return ResonanceFit(
        resonances_rad_s=ps,
        antiresonances_rad_s=zs,
        resonance_damping=dp,
        antiresonance_damping=dz,
        gain=float(math.exp(x[0])),
        integrator=integrator,
        tau_s=None if integrator else float(math.exp(x[1])),
        delay_s=float(x[2]),
        fit_pct=float(100.0 * (1.0 - err / spread)) if spread > 0 else float("nan"),
        resonances_ci95_rad_s=ph,
        antiresonances_ci95_rad_s=zh,
    )
