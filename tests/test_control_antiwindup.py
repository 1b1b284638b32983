"""Back-calculation anti-windup: the exact rule of each law, not only a bound on the overshoot.

hil/control/limits.py and base.py document it as: the integrating element's input gets
Kt * (u_clamped - u_unlimited); Kt = null (the default) means 1/d0, d0 the integrating
element's feedthrough, so that the clamp's excess is removed in one step.

- Integer integrator (PI, PID, PID^k, split FO-PI; ``IntegralLaw``):
  I_n = I_{n-1} + inc_n + Kt T (u_n - u_unlimited_n) and u_unlimited_n = I_{n-1} + inc_n
  + P_n + D_n, so I_n - (u_n - P_n - D_n) = (1 - Kt T) (I_{n-1} + inc_n - (u_n - P_n - D_n)).
  With Kt = 1/T: after a clamped step I_n = u_n - P_n - D_n exactly (the excess goes in
  one step).
- Non-split FO-PI (``FopiDirectLaw``): the operator F (a realisation of s^-alpha) has
  feedthrough d0, so its output is needed before the clamp is known; the correction
  Kt * excess_n enters F's input at step n+1. F is linear, so the I term at n+1 is that of
  the same law without the correction plus d0 Kt excess_n: with Kt = 1/d0, exactly the
  excess of step n.

P, D, d0 and every expected value are computed here from the formulas (GL weights from
scipy's binomials, Tustin's feedthrough as G(2/T)), never read back from the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import binom

from hil.control.approx import crone1, oustaloup
from hil.control.base import Controller
from hil.control.fopi import make_fopi
from hil.control.integer import make_pi, make_pid
from hil.control.limits import Limits
from hil.control.pidk import make_pidk

T = 1e-3
CDM = dict(kp=0.9754, ki=72.178, kd=-0.00278)  # docs/papers.md, "Eq. (14): the CDM gains"
FOPI = dict(kp=0.0016004, ki=0.044671, alpha=0.95)  # docs/papers.md, Dulf's gains
# rounding only: every quantity is a handful of products and sums of O(1..1e3) numbers
RTOL = 1e-12


def _gl_weights(k: float, memory: int) -> np.ndarray:
    """T^-k (-1)^j binom(k, j), j = 0..L: the GL weights of Ma & Hori eq. (17)."""
    j = np.arange(memory + 1)
    return T ** (-k) * (-1.0) ** j * binom(k, j)


class Terms:
    """P and D of an integer-integrator law, computed here from the measurement history."""

    def __init__(self, kp: float, kd: float, k: float | None, memory: int, on_error: bool):
        self.kp, self.kd, self.on_error = kp, kd, on_error
        self.w = None if k is None else _gl_weights(k, memory)
        self.hist: list[float] = []

    def step(self, r: float, y: float) -> tuple[float, float]:
        x = (r - y) if self.on_error else -y
        p = self.kp * x
        if self.w is None:
            return p, 0.0
        self.hist.insert(0, x)
        h = np.array(self.hist[: self.w.size])
        return p, self.kd * float(self.w[: h.size] @ h)


# law maker, ki, and the Terms that describe its P and D
INTEGER_LAWS = {
    "pi": (lambda: make_pi(0.2, 5.0, T), 5.0, lambda: Terms(0.2, 0.0, None, 0, True)),
    "pid set-point-I": (
        lambda: make_pid(**CDM, period=T),
        CDM["ki"],
        lambda: Terms(CDM["kp"], CDM["kd"], 1.0, 1, False),
    ),
    "pid error": (
        lambda: make_pid(**CDM, period=T, setpoint_weighting="error"),
        CDM["ki"],
        lambda: Terms(CDM["kp"], CDM["kd"], 1.0, 1, True),
    ),
    "pidk k=0.5 L=50": (
        lambda: make_pidk(**CDM, k=0.5, period=T, memory=50),
        CDM["ki"],
        lambda: Terms(CDM["kp"], CDM["kd"], 0.5, 50, False),
    ),
    "pidk k=0.8 L=7": (
        lambda: make_pidk(**CDM, k=0.8, period=T, memory=7),
        CDM["ki"],
        lambda: Terms(CDM["kp"], CDM["kd"], 0.8, 7, False),
    ),
}


def _inputs(n: int = 120) -> tuple[np.ndarray, np.ndarray]:
    """A setpoint with steps both ways and a moving measurement: the clamp acts from
    above and from below, and D (on the measurement or the error) is never zero."""
    k = np.arange(n)
    r = np.where(k < 40, 50.0, np.where(k < 80, -40.0, 60.0))
    y = 10.0 * np.sin(0.07 * k) + 0.005 * k
    return r, y


def _run_integer(name: str, limits: Limits):
    make, ki, terms = INTEGER_LAWS[name]
    ctrl = Controller(make(), limits, T)
    pd = terms()
    r, y = _inputs()
    rows = []
    prev_integral = 0.0
    for rn, yn in zip(r, y, strict=True):
        p, d = pd.step(rn, yn)
        out = ctrl.step(rn, yn)
        clamped = out.u != out.u_unlimited
        rows.append((out.u, out.integral, prev_integral, T * ki * (rn - yn), p, d, clamped))
        prev_integral = out.integral
    return rows


def _close(got: float, want: float, *scale: float) -> bool:
    return math.isclose(got, want, rel_tol=RTOL, abs_tol=RTOL * max(1.0, *map(abs, scale)))


@pytest.mark.parametrize("name", list(INTEGER_LAWS))
def test_default_tracking_gain_removes_the_excess_in_one_step(name: str) -> None:
    """Kt = null = 1/T: after every clamped step I_n = u_n - P_n - D_n, to rounding."""
    limits = Limits.symmetric(0.8)  # tracking_gain None: the config default
    rows = _run_integer(name, limits)
    n_clamped = 0
    for u, integral, _, _, p, d, clamped in rows:
        if clamped:
            n_clamped += 1
            assert _close(integral, u - p - d, u, p, d), (name, integral, u - p - d)
    # the clamp acted from both sides, many times
    assert n_clamped > 20
    assert {np.sign(r[0]) for r in rows if r[6]} == {-1.0, 1.0}


@pytest.mark.parametrize("name", list(INTEGER_LAWS))
@pytest.mark.parametrize("kt_t", [0.1, 0.5, 0.9, 1.5])
def test_explicit_tracking_gain_is_the_closed_form_partial_correction(
    name: str, kt_t: float
) -> None:
    """Kt given: I_n - (u_n - P_n - D_n) = (1 - Kt T)(I_{n-1} + Ki T e_n - (u_n - P_n - D_n))."""
    rows = _run_integer(name, Limits.symmetric(0.8, tracking_gain=kt_t / T))
    n_clamped = 0
    for u, integral, prev, inc, p, d, clamped in rows:
        if not clamped:
            assert _close(integral, prev + inc, prev, inc)  # plain backward Euler
            continue
        n_clamped += 1
        target = u - p - d
        want = target + (1.0 - kt_t) * (prev + inc - target)
        assert _close(integral, want, u, p, d, prev), (name, kt_t, integral, want)
    assert n_clamped > 20


@pytest.mark.parametrize("kt_t", [1.0, 0.5, 0.1, 0.02])
def test_pi_saturated_at_constant_error_converges_geometrically(kt_t: float) -> None:
    """A PI held in saturation at constant e (no plant): x_n = I_n - (u_max - Kp e) obeys
    x_n = (1 - c)(x_{n-1} + Ki T e), c = Kt T, so x_n = x* + (1 - c)^n (x_0 - x*) with
    x* = (1 - c) Ki T e / c and x_0 = -(u_max - Kp e). c = 1 (the default) is x_n = 0."""
    kp, ki, e, umax = 0.2, 20.0, 10.0, 1.0  # Kp e = 2 > u_max: clamped from the start
    tg = None if kt_t == 1.0 else kt_t / T
    ctrl = Controller(make_pi(kp, ki, T), Limits.symmetric(umax, tracking_gain=tg), T)
    target = umax - kp * e
    inc = ki * T * e
    x_star = (1 - kt_t) * inc / kt_t
    x0 = -target
    for n in range(1, 200):
        out = ctrl.step(e, 0.0)
        assert out.u == umax and out.u_unlimited > umax
        want = target + x_star + (1 - kt_t) ** n * (x0 - x_star)
        assert _close(out.integral, want, target, inc / kt_t), (n, out.integral, want)


@pytest.mark.parametrize("realisation", ["crone1", "gl"])
def test_split_fopi_default_gain_leaves_u_minus_kp_e(realisation: str) -> None:
    """Split FO-PI: an integer integrator after Ki s^(1-alpha), P = Kp e, no D."""
    ctrl = Controller(
        make_fopi(**FOPI, period=T, realisation=realisation, memory=500),
        Limits.symmetric(0.5),
        T,
    )
    n_clamped = 0
    for k in range(400):
        r = 100.0 if k < 250 else -100.0
        y = 0.1 * k
        out = ctrl.step(r, y)
        if out.u != out.u_unlimited:
            n_clamped += 1
            p = FOPI["kp"] * (r - y)
            assert _close(out.integral, out.u - p, out.u, p), (k, out.integral, out.u - p)
    assert n_clamped > 100


# -- non-split FO-PI: the correction enters the operator one step later ---------------------


def _tustin_feedthrough(g) -> float:
    """d0 of the Tustin discretisation: z -> infinity is s = 2/T, so d0 = G(2/T)."""
    s = 2.0 / T
    return float(np.real(g.gain * np.prod(s - g.zeros) / np.prod(s - g.poles)))


A = FOPI["alpha"]
BAND = (0.3, 30.0)
D0 = {
    "gl": T**A,  # T^alpha c_0, c_0 = 1
    "constant_cost": T**A,  # the same GL weights, c_0 applied exactly
    "crone1": _tustin_feedthrough(crone1(-A, *BAND, 2)),
    "oustaloup": _tustin_feedthrough(oustaloup(-A, *BAND, 2)),
}


def _direct(realisation: str):
    return make_fopi(**FOPI, period=T, realisation=realisation, split=False, memory=300)


@pytest.mark.parametrize("realisation", list(D0))
@pytest.mark.parametrize("kt_d0", [None, 0.5, 0.1, 3.0])
def test_non_split_fopi_one_step_correction(realisation: str, kt_d0: float | None) -> None:
    """Against the same law unlimited, fed the same inputs: identical until the first
    clamped step n; at n+1 the I terms differ by Kt d0 excess_n (= excess_n with the
    default Kt = 1/d0), and the unlimited commands by the same amount."""
    law = _direct(realisation)
    assert math.isclose(law.op.feedthrough, D0[realisation], rel_tol=1e-9)
    tg = None if kt_d0 is None else kt_d0 / D0[realisation]
    lim = Controller(law, Limits.symmetric(0.5, tracking_gain=tg), T)
    free = Controller(_direct(realisation), Limits.symmetric(1e9, anti_windup="none"), T)
    excess = None
    for k in range(300):
        r, y = 100.0, 0.2 * k  # the error shrinks; Kp e + I rises to the limit at some k
        a = lim.step(r, y).copy()
        b = free.step(r, y).copy()
        if excess is not None:
            want = (1.0 if kt_d0 is None else kt_d0) * excess
            assert _close(a.integral - b.integral, want, a.integral, b.integral), (k, want)
            assert _close(a.u_unlimited - b.u_unlimited, want, a.u_unlimited, b.u_unlimited)
            return
        assert a.integral == b.integral and a.u_unlimited == b.u_unlimited
        if a.u != a.u_unlimited:
            assert k > 5  # a few free steps first: the operator has a history
            excess = a.u - a.u_unlimited
            assert excess < -1e-3
    raise AssertionError("the command never reached the limit")


def test_non_split_gl_fopi_against_an_independent_gl_sum() -> None:
    """The whole clamped run of the non-split GL FO-PI: I_n = T^alpha sum_j c_j x_{n-j}
    with x_n = Ki e_n + (1/T^alpha)(u_{n-1} - u_unlimited_{n-1}), written out here."""
    memory = 80
    ctrl = Controller(_direct_gl(memory), Limits.symmetric(0.3), T)
    w = _gl_weights(-A, memory)  # T^alpha (-1)^j binom(-alpha, j)
    xs: list[float] = []
    corr = 0.0
    n_clamped = 0
    for k in range(400):
        r, y = (100.0 if k < 200 else -100.0), 0.05 * k
        out = ctrl.step(r, y)
        xs.insert(0, FOPI["ki"] * (r - y) + corr)
        h = np.array(xs[: memory + 1])
        want = float(w[: h.size] @ h)
        assert _close(out.integral, want, *(w[: h.size] * h)), (k, out.integral, want)
        assert _close(out.u_unlimited, FOPI["kp"] * (r - y) + want, out.u_unlimited)
        corr = (out.u - out.u_unlimited) / T**A
        n_clamped += out.u != out.u_unlimited
    assert n_clamped > 100


def _direct_gl(memory: int):
    return make_fopi(**FOPI, period=T, realisation="gl", split=False, memory=memory)
