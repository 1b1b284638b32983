"""Inertias and stiffnesses of a chain from its identified frequencies (for `hil design cdm`).

The motor-speed response of a free chain driven at the motor is

    G(s) = 1/(J_t s) * prod (1 + s^2/wz_i^2) / prod (1 + s^2/wp_i^2)

(undamped), the zeros being the chain's modes with the motor held, the poles its free modes.
Two inertias (J_m -K- J_l): wz^2 = K/J_l, wp^2 = K (1/J_m + 1/J_l), so
J_l/J_m = wp^2/wz^2 - 1, J_m + J_l = J_t, K = J_l wz^2.
Three inertias (J_m -K_g- J_g -K_s- J_l), from the characteristic polynomials:

    prod wz^2 = K_g K_s / (J_g J_l)              sum wz^2 = (K_g + K_s)/J_g + K_s/J_l
    prod wp^2 = K_g K_s J_t / (J_m J_g J_l)      sum wp^2 = K_g/J_m + (K_g + K_s)/J_g + K_s/J_l

so J_m = J_t prod wz^2 / prod wp^2 and K_g = J_m (sum wp^2 - sum wz^2); J_g (with
J_l = J_t - J_m - J_g and K_s from the first product) is the root of the zeros' sum,
found by bracketing on a grid of J_g (two roots can exist: the one with the stiffer mesh,
K_g > K_s, is the geared rig's and is returned first).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.optimize


def two_inertia(j_total: float, w_anti: float, w_res: float) -> dict[str, float]:
    """J_m, J_l, K of the two-inertia chain with these frequencies (rad/s)."""
    if not 0 < w_anti < w_res:
        raise ValueError(f"anti-resonance {w_anti:g} must be below the resonance {w_res:g}")
    ratio = (w_res / w_anti) ** 2 - 1.0
    jm = j_total / (1.0 + ratio)
    jl = j_total - jm
    return {"jm": jm, "jl": jl, "ks": jl * w_anti**2}


def three_inertia(j_total: float, w_anti: tuple, w_res: tuple) -> list[dict[str, float]]:
    """Every (J_m, J_g, J_l, K_g, K_s) with these two anti-resonances and resonances."""
    z1, z2 = sorted(w**2 for w in w_anti)
    p1, p2 = sorted(w**2 for w in w_res)
    if not z1 < p1 < z2 < p2:
        raise ValueError("zeros and poles must interlace: wz1 < wp1 < wz2 < wp2")
    jm = j_total * z1 * z2 / (p1 * p2)
    kg = jm * (p1 + p2 - z1 - z2)
    rest = j_total - jm

    def parts(jg: float) -> tuple[float, float]:
        jl = rest - jg
        return jl, z1 * z2 * jg * jl / kg

    def miss(jg: float) -> float:
        jl, ks = parts(jg)
        return (kg + ks) / jg + ks / jl - (z1 + z2)

    grid = np.linspace(rest * 1e-4, rest * (1 - 1e-4), 2001)
    vals = np.array([miss(g) for g in grid])
    out = []
    for i in np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:])):
        jg = scipy.optimize.brentq(miss, grid[i], grid[i + 1], xtol=1e-15 * rest)
        jl, ks = parts(jg)
        out.append({"jm": jm, "jg": jg, "jl": jl, "kg": kg, "ks": ks})
    out.sort(key=lambda c: -c["kg"] / c["ks"])
    if not out or not all(math.isfinite(v) for c in out for v in c.values()):
        raise ValueError("no three-inertia chain has these frequencies")
    return out
