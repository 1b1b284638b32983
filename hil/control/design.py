"""Controller design: Dulf's optimum-magnitude FO-PI, Kessler's PI, the CDM PID of Ma & Hori.

All formulas are the corrected forms of docs/papers.md:

- **FO-PI (Dulf, Şuşcă & Kovács)** for P(s) = K/(T s + 1): at the design frequency w the
  open loop must satisfy |C P| = k/sqrt(1-k^2) and angle(C P) = -90 deg (closed-loop
  magnitude k). Solving C(jw) = Kp + Ki w^-alpha e^(-j alpha pi/2) for that complex value
  directly (the paper's printed equations have sign typos):
  Ki = -M sin(phi) / (w^-alpha sin(alpha pi/2)),  Kp = M cos(phi) - Ki w^-alpha cos(alpha pi/2)
  with M = k/sqrt(1-k^2)/|P(jw)| and phi = -pi/2 - angle P(jw). Kp >= 0 needs
  alpha >= alpha_min = -2 phi / pi = 1 - (2/pi) atan(w T). w is where the conditions are
  imposed, not the loop's true gain crossover (computed separately).
- **Kessler (optimum magnitude)**: C(s) = 1/(Ti s), Ti = 2 K T.
- **CDM PID on the two-inertia model** (Ma & Hori eq. 14, J_M = Jm + Jg, J_L = Jl):
  Kp = (10 sqrt2 / 11) sqrt(Jl Ks), Ki = 4/11 Ks, Kd = 5/11 Jl - (Jm + Jg).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from hil.control import approx


class DesignError(ValueError):
    """An infeasible design request; the message states the feasible range."""


#: where :func:`loop_margins` searches the gain crossover by default, rad/s
MARGIN_RANGE_RAD_S = (1e-4, 1e6)


def _check_finite(what: str, **values: float) -> None:
    """A design whose numbers overflow or vanish in floating point is infeasible, not NaN."""
    bad = {k: v for k, v in values.items() if not math.isfinite(v)}
    if bad:
        shown = ", ".join(f"{k} = {v}" for k, v in bad.items())
        raise DesignError(f"{what} not finite in floating point ({shown}): inputs out of range")


@dataclass(frozen=True)
class LoopMargins:
    gain_crossover_rad_s: float
    phase_margin_deg: float


def first_order_plant(gain: float, tau: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda w: gain / (1j * np.asarray(w, dtype=float) * tau + 1.0)


def fopi_response(kp: float, ki: float, alpha: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda w: kp + ki * approx.exact_response(-alpha, w)


def loop_margins(
    loop: Callable[[np.ndarray], np.ndarray],
    w_lo: float = MARGIN_RANGE_RAD_S[0],
    w_hi: float = MARGIN_RANGE_RAD_S[1],
) -> LoopMargins:
    """Gain crossover (the highest frequency where |L| falls through 1) and phase margin."""
    w = np.geomspace(w_lo, w_hi, 4000)
    h = loop(w)
    mag = np.log(np.abs(h))
    phase = np.unwrap(np.angle(h))
    idx = np.nonzero((mag[:-1] > 0) & (mag[1:] <= 0))[0]
    if idx.size == 0:
        return LoopMargins(math.nan, math.nan)
    i = int(idx[-1])
    wc = brentq(lambda x: math.log(abs(loop(np.array([x]))[0])), w[i], w[i + 1], xtol=1e-12)
    # phase continued from the unwrapped grid
    ph = float(np.angle(loop(np.array([wc]))[0]))
    ph += round((phase[i] - ph) / (2 * math.pi)) * 2 * math.pi
    return LoopMargins(float(wc), float(math.degrees(ph) + 180.0))


def dulf_alpha_min(plant_tau: float, wgc: float) -> float:
    return 1.0 - 2.0 / math.pi * math.atan(wgc * plant_tau)


def _check_plant(gain: float, tau: float) -> None:
    if not (math.isfinite(gain) and gain > 0):
        raise DesignError(f"plant gain must be > 0, got {gain}")
    if not (math.isfinite(tau) and tau > 0):
        raise DesignError(f"plant time constant must be > 0 s, got {tau} (feasible: any T > 0)")


def dulf_gains(gain: float, tau: float, wgc: float, alpha: float, k: float) -> tuple[float, float]:
    """(Kp, Ki) of C = Kp + Ki/s^alpha meeting Dulf's two conditions at ``wgc``."""
    _check_plant(gain, tau)
    if not (math.isfinite(wgc) and wgc > 0):
        raise DesignError(f"design frequency must be > 0 rad/s, got {wgc}")
    if not (0 < k < 1):
        raise DesignError(f"k must satisfy 0 < k < 1 (closed-loop magnitude at w), got {k}")
    a_min = dulf_alpha_min(tau, wgc)
    if not (a_min <= alpha < 2 and alpha > 0):
        raise DesignError(
            f"alpha = {alpha} cannot reach angle(C P) = -90 deg at w = {wgc} rad/s with Kp >= 0: "
            f"feasible range {a_min:.6f} <= alpha < 2 (alpha_min = 1 - (2/pi) atan(w T))"
        )
    p = complex(first_order_plant(gain, tau)(np.array([wgc]))[0])
    m = k / math.sqrt(1.0 - k * k) / abs(p)
    phi = -math.pi / 2 - math.atan2(p.imag, p.real)
    wa = wgc ** (-alpha)
    ki = -m * math.sin(phi) / (wa * math.sin(alpha * math.pi / 2))
    kp = m * math.cos(phi) - ki * wa * math.cos(alpha * math.pi / 2)
    _check_finite("FO-PI gains", kp=kp, ki=ki)
    return kp, ki


@dataclass(frozen=True)
class FopiDesign:
    kp: float
    ki: float
    alpha: float
    alpha_min: float
    wgc: float
    k: float
    margins: LoopMargins
    approx: dict | None = None

    def as_dict(self) -> dict:
        d = {
            "kp": self.kp,
            "ki": self.ki,
            "alpha": self.alpha,
            "alpha_min": self.alpha_min,
            "design_frequency_rad_s": self.wgc,
            "k": self.k,
            "phase_margin_deg": self.margins.phase_margin_deg,
            "gain_crossover_rad_s": self.margins.gain_crossover_rad_s,
        }
        if self.approx is not None:
            d["approx"] = self.approx
        return d


def design_fopi(
    gain: float,
    tau: float,
    wgc: float,
    k: float,
    alpha: float,
    *,
    approx_kind: str | None = None,
    order: int = 2,
    band: tuple[float, float] | None = None,
) -> FopiDesign:
    """Dulf's FO-PI at a given alpha (a free choice above alpha_min: the caller states it).

    With ``approx_kind`` ('crone1' or 'oustaloup') the controller Kp + Ki * G(s), G the
    approximant of s^-alpha over ``band`` (default [w/10, 10 w], the paper's), is returned
    as num/den with its own margins and DC gain.
    """
    _check_plant(gain, tau)
    a_min = dulf_alpha_min(tau, wgc) if (wgc > 0 and math.isfinite(wgc)) else math.nan
    plant = first_order_plant(gain, tau)
    kp, ki = dulf_gains(gain, tau, wgc, alpha, k)
    c = fopi_response(kp, ki, alpha)
    margins = loop_margins(lambda w: c(w) * plant(w))
    ap = None
    if approx_kind is not None:
        wb, wh = band if band is not None else (wgc / 10.0, wgc * 10.0)
        if approx_kind == "crone1":
            g = approx.crone1(-alpha, wb, wh, order)
        elif approx_kind == "oustaloup":
            g = approx.oustaloup(-alpha, wb, wh, order)
        else:
            raise DesignError(f"approximation must be 'crone1' or 'oustaloup', got {approx_kind!r}")
        num, den = approx.fopi_rational(kp, ki, g)
        ca = lambda w: np.polyval(num, 1j * np.asarray(w)) / np.polyval(den, 1j * np.asarray(w))  # noqa: E731
        am = loop_margins(lambda w: ca(w) * plant(w))
        err = approx.approximation_error(
            -alpha, g.response(approx.band_grid(wb, wh)), approx.band_grid(wb, wh), g.dc_gain
        )
        _check_finite(
            f"{approx_kind} approximant over [{wb:g}, {wh:g}] rad/s (order {order})",
            **{f"num[{i}]": float(x) for i, x in enumerate(num)},
            **{f"den[{i}]": float(x) for i, x in enumerate(den)},
        )
        dc = float(num[-1] / den[-1])
        _check_finite("the approximant's DC gain", dc_gain=dc)
        ap = {
            "kind": approx_kind,
            "order": order,
            "band_rad_s": [wb, wh],
            "num": [float(x) for x in num],
            "den": [float(x) for x in den],
            "phase_margin_deg": am.phase_margin_deg,
            "gain_crossover_rad_s": am.gain_crossover_rad_s,
            "dc_gain": dc,
            "steady_state_error_pct": 100.0 / (1.0 + gain * dc),
            "s_alpha_error": {
                "max_mag_db": err.max_mag_db,
                "max_phase_deg": err.max_phase_deg,
            },
        }
    return FopiDesign(kp, ki, alpha, a_min, wgc, k, margins, ap)


def kessler_pi(gain: float, tau: float) -> dict:
    """Kessler's optimum magnitude: C = 1/(Ti s), Ti = 2 K T; and its true phase margin."""
    _check_plant(gain, tau)
    ti = 2.0 * gain * tau
    if not (math.isfinite(ti) and ti > 0):
        raise DesignError(
            f"Ti = 2 K T = {ti} is out of floating-point range (K = {gain}, T = {tau})"
        )
    plant = first_order_plant(gain, tau)
    m = loop_margins(lambda w: plant(w) / (1j * np.asarray(w) * ti))
    ki = 1.0 / ti
    _check_finite("Kessler PI", ki=ki)
    return {
        "ti": ti,
        "kp": 0.0,
        "ki": ki,
        "phase_margin_deg": m.phase_margin_deg,
        "gain_crossover_rad_s": m.gain_crossover_rad_s,
    }


def cdm_pid(jm: float, jg: float, jl: float, ks: float) -> dict:
    """Ma & Hori eq. (14) on the two-inertia model J_M = Jm + Jg, J_L = Jl (corrected)."""
    for name, v in (("jm", jm), ("jg", jg), ("jl", jl), ("ks", ks)):
        if not (math.isfinite(v) and v > 0):
            raise DesignError(f"{name} must be > 0, got {v}")
    out = {
        "kp": 10.0 * math.sqrt(2.0) / 11.0 * math.sqrt(jl * ks),
        "ki": 4.0 / 11.0 * ks,
        "kd": 5.0 / 11.0 * jl - (jm + jg),
    }
    _check_finite("CDM gains", **out)
    return out
