"""Stability margins of the sampled loop, from the model: pure maths (no I/O, no clock).

The loop as `hil sim` runs it, linearised (backlash in contact; saturation and encoder
quantisation left to the time-domain runs):

- plant: the rig's linear model (:func:`plant_emulator.models.linear_model`) with the
  command u[n] applied from t_n + d until t_{n+1} + d (d = the computation delay, 0 <= d
  <= T), so one interval sees u[n-1] for d and u[n] for T - d;
- measurement: the encoder's speed estimate (theta[n] - theta[n-1]) / T, the motor speed
  averaged over the last period (Delta below);
- controller: the real control law's impulse response from the measured speed to the
  command (setpoint 0), which must settle to a constant (an integrator) within
  :data:`MAX_TAPS` samples.

``margins(cfg)`` gives the phase margin (the least over every gain crossover), the gain
margin (the least over every -180 deg crossing), the sensitivity peak Ms = max |1/(1+L)|
(peaks refined), and whether the closed loop's eigenvalues lie inside the unit circle.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg

#: the longest controller impulse response read (GL memory L + 2 for a PID^k)
MAX_TAPS = 1 << 16
#: the largest closed-loop state matrix whose eigenvalues are computed
MAX_STATES = 3000
N_GRID = 2000


@dataclass(frozen=True)
class Margins:
    phase_margin_deg: float  #: inf: |L| never crosses 1
    gain_crossover_rad_s: float | None
    gain_margin_db: float  #: inf: the phase never crosses -180 deg
    phase_crossover_rad_s: float | None
    ms: float  #: max |S(e^{jwT})|
    ms_rad_s: float
    stable: bool | None  #: closed-loop eigenvalues inside the unit circle (None: too many states)
    spectral_radius: float | None

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SampledPlant:
    """x[n+1] = Phi x + G0 u[n] + G1 u[n-1]; Delta[n+1] = c_phi x + g0 u[n] + g1 u[n-1];
    y[n] = Delta[n] / T (the measured speed)."""

    phi: np.ndarray
    g0: np.ndarray
    g1: np.ndarray
    c_phi: np.ndarray
    d0: float
    d1: float
    period: float


def _integrals(a: np.ndarray, b: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A tau}, int_0^tau e^{A s} ds B) by one matrix exponential."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a
    m[:n, n] = b
    e = scipy.linalg.expm(m * tau)
    return e[:n, :n], e[:n, n]


def sample_plant(a, b, c, period: float, delay: float) -> SampledPlant:
    """The sampled plant of (A, B, C) (C: the motor speed row) with delay ``delay``."""
    if not 0.0 <= delay <= period:
        raise ValueError(
            f"margins need 0 <= computation delay <= T, got {delay} s (T = {period} s)"
        )
    n = a.shape[0]
    aa = np.zeros((n + 1, n + 1))  # [x; theta], theta' = C x
    aa[:n, :n] = a
    aa[n, :n] = c.ravel()
    bb = np.r_[np.ravel(b), 0.0]
    e_late, int_late = _integrals(aa, bb, period - delay)  # u[n] over the last T - d
    e_early, int_early = _integrals(aa, bb, delay)  # u[n-1] over the first d
    g1 = e_late @ int_early
    phi = e_late @ e_early
    return SampledPlant(phi[:n, :n], int_late[:n], g1[:n], phi[n, :n], int_late[n], g1[n], period)


def plant_response(p: SampledPlant, w: np.ndarray) -> np.ndarray:
    """Y/U at z = e^{j w T}: the measured speed per command."""
    n = p.phi.shape[0]
    out = np.empty(len(w), dtype=complex)
    eye = np.eye(n)
    for i, wi in enumerate(np.asarray(w, dtype=float)):
        z = np.exp(1j * wi * p.period)
        x = np.linalg.solve(z * eye - p.phi, p.g0 + p.g1 / z)
        out[i] = (p.c_phi @ x + p.d0 + p.d1 / z) / (z * p.period)
    return out


def controller_taps(law, period: float) -> tuple[np.ndarray, float]:
    """(h, c): the law's response u[n] to a unit impulse of the measured speed (setpoint 0),
    h_0..h_{N-1}, and the constant c that h_n keeps for n >= N (an integrator's tail)."""
    law.reset()
    h = []
    same = 0
    scale = 0.0
    for n in range(MAX_TAPS):
        u = law.output(0.0, 1.0 if n == 0 else 0.0)
        law.commit(0.0, 0)
        h.append(u)
        scale = max(scale, abs(u))
        same = same + 1 if n > 0 and abs(u - h[-2]) <= 1e-14 * scale else 0
        if same >= 2:
            law.reset()
            return np.array(h[:-2]), float(u)
    law.reset()
    raise ValueError(
        f"the controller's impulse response does not settle to a constant within {MAX_TAPS} "
        "samples (a slow IIR realisation): no margins"
    )


def controller_response(h: np.ndarray, c: float, w: np.ndarray, period: float) -> np.ndarray:
    """C(e^{jwT}) = sum_n h_n z^-n + c z^-N / (1 - z^-1), in chunks of frequencies."""
    w = np.asarray(w, dtype=float)
    zinv = np.exp(-1j * w * period)
    chunk = max(1, (1 << 21) // h.size)
    n = np.arange(h.size)
    fir = np.concatenate(
        [np.exp(-1j * np.outer(w[i : i + chunk] * period, n)) @ h for i in range(0, w.size, chunk)]
    )
    return fir + c * zinv**h.size / (1.0 - zinv)


def closed_loop_matrix(p: SampledPlant, h: np.ndarray, c: float) -> np.ndarray:
    """The closed loop's state matrix: [x, Delta, u_prev, q_1..q_{N-1}, acc], q_j = y[n-j],
    acc = sum_{i >= N} y[n-i]; u[n] = sum_{i<N} h_i y[n-i] + c acc."""
    nx, big_n = p.phi.shape[0], h.size
    nq = big_n - 1
    size = nx + 2 + nq + 1
    i_d, i_v, i_q, i_acc = nx, nx + 1, nx + 2, nx + 2 + nq
    y_row = np.zeros(size)
    y_row[i_d] = 1.0 / p.period
    u_row = h[0] * y_row
    u_row[i_q : i_q + nq] += h[1:]
    u_row[i_acc] += c
    m = np.zeros((size, size))
    m[:nx, :nx] = p.phi
    m[:nx, :] += np.outer(p.g0, u_row)
    m[:nx, i_v] += p.g1
    m[i_d, :nx] = p.c_phi
    m[i_d, :] += p.d0 * u_row
    m[i_d, i_v] += p.d1
    m[i_v, :] = u_row
    if nq:
        m[i_q, :] = y_row
        for j in range(1, nq):
            m[i_q + j, i_q + j - 1] = 1.0
        m[i_acc, i_q + nq - 1] += 1.0
    else:
        m[i_acc, :] += y_row
    m[i_acc, i_acc] += 1.0
    return m


def _wrap_deg(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def _crossings(w: np.ndarray, f, values: np.ndarray) -> list[float]:
    """Roots of ``f`` (scalar) bracketed by sign changes of ``values`` on ``w``."""
    from scipy.optimize import brentq

    out = []
    s = np.sign(values)
    for i in np.nonzero(s[:-1] * s[1:] < 0)[0]:
        try:
            out.append(brentq(f, w[i], w[i + 1], xtol=1e-12 * w[i + 1]))
        except ValueError:
            continue
    return out


def loop_margins(
    loop, period: float, stable: bool | None = None, rho: float | None = None
) -> Margins:
    """Margins of ``loop(w) -> L(e^{jwT})`` (complex array) over 1e-3 rad/s .. pi/T."""
    from scipy.optimize import minimize_scalar

    w = np.geomspace(1e-3, math.pi / period * (1 - 1e-9), N_GRID)
    lw = loop(w)

    def log_mag(x: float) -> float:
        return float(np.log(np.abs(loop(np.array([x]))[0])))

    def phase_to_180(x: float) -> float:
        return float(_wrap_deg(np.degrees(np.angle(loop(np.array([x]))[0])) + 180.0))

    pm, wc = math.inf, None
    for x in _crossings(w, log_mag, np.log(np.abs(lw))):
        val = phase_to_180(x)
        if val < pm:
            pm, wc = val, x
    ph = _wrap_deg(np.degrees(np.angle(lw)) + 180.0)
    ph_ok = np.abs(ph) < 90.0  # a sign change near +-180 is the wrap, not a crossing
    gm, wp = math.inf, None
    for x in _crossings(w, phase_to_180, np.where(ph_ok, ph, np.nan)):
        val = -20 * math.log10(abs(loop(np.array([x]))[0]))
        if val < gm:
            gm, wp = val, x
    s = np.abs(1.0 / (1.0 + lw))
    i = int(np.argmax(s))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    res = minimize_scalar(
        lambda x: -abs(1.0 / (1.0 + loop(np.array([x]))[0])), bounds=(lo, hi), method="bounded"
    )
    ms, wms = (float(-res.fun), float(res.x)) if -res.fun > s[i] else (float(s[i]), float(w[i]))
    return Margins(pm, wc, gm, wp, ms, wms, stable, rho)


def margins(cfg) -> Margins:
    """The sampled loop's margins for an :class:`~hil.config.ExperimentConfig`."""
    from hil.daemon.controller_builder import build_law
    from plant_emulator.models import chain_from_params, linear_model

    period = cfg.timing.period_s
    a, b, c, _ = linear_model(chain_from_params(cfg.rig.model, cfg.rig.drive))
    p = sample_plant(a, b, c, period, cfg.command_delay_s)
    h, tail = controller_taps(build_law(cfg.controller, period), period)
    stable, rho = None, None
    if h.size + p.phi.shape[0] + 2 <= MAX_STATES:
        rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(p, h, tail)))))
        stable = rho < 1.0
    return loop_margins(
        lambda w: -controller_response(h, tail, w, period) * plant_response(p, w),
        period,
        stable,
        rho,
    )
