"""Control laws in closed loop: PID^k, FO-PI (split and not), integer PI/PID; limits,
anti-windup, bumpless switching, faults, and property tests of the limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import signal

from hil.config import CONFIG_DIR, load_config, parse_config
from hil.control.approx import crone1, fopi_rational, oustaloup
from hil.control.base import Controller
from hil.control.design import dulf_gains
from hil.control.fopi import REALISATIONS, make_fopi
from hil.control.integer import make_pi, make_pid
from hil.control.limits import Limits
from hil.control.pidk import make_pidk
from hil.daemon.controller_builder import build_controller, switch_controller
from hil.metrics import step_metrics

T = 1e-3
K_MOTOR, TAU_MOTOR = 194.0, 0.06025  # Dulf's DC motor
J_RIGID = 0.007  # Ma & Hori's Jm + Jg + Jl as one rigid body (kg m^2)
CDM = dict(kp=0.9754, ki=72.178, kd=-0.00278)  # docs/papers.md, "Eq. (14): the CDM gains"


def closed_loop(ctrl: Controller, setpoints, plant, y0: float = 0.0):
    """Run ``ctrl`` against ``plant(y, u) -> y_next``; measurement y, command held 1 step."""
    y = y0
    ys, us, sat = [], [], []
    for r in setpoints:
        o = ctrl.step(r, y)
        ys.append(y)
        us.append(o.u)
        sat.append(o.saturated)
        y = plant(y, o.u)
    return np.array(ys), np.array(us), np.array(sat)


_A_MOTOR = math.exp(-T / TAU_MOTOR)


def dc_motor_loop(ctrl: Controller, setpoints, y0: float = 0.0):
    """Exact ZOH discretisation of K/(tau s + 1): y+ = a y + K (1 - a) u."""
    return closed_loop(
        ctrl, setpoints, lambda y, u: _A_MOTOR * y + K_MOTOR * (1 - _A_MOTOR) * u, y0
    )


def rigid_loop(ctrl: Controller, setpoints, y0: float = 0.0):
    """A rigid body J dw/dt = u, exact for a held torque."""
    return closed_loop(ctrl, setpoints, lambda y, u: y + T * u / J_RIGID, y0)


def wide() -> Limits:
    return Limits.symmetric(1e9, anti_windup="none")


# -- PID^k ---------------------------------------------------------------------------------


def test_pidk_with_k_1_is_plain_set_point_i_pid() -> None:
    """An independent plain PID (written here) against PID^k with k = 1, L = 100."""
    ctrl = Controller(make_pidk(**CDM, k=1.0, period=T, memory=100), wide(), T)
    rng = np.random.default_rng(0)
    r = rng.normal(50, 5, 400)
    y = rng.normal(45, 5, 400)
    integral, y_prev = 0.0, 0.0
    for rn, yn in zip(r, y, strict=True):
        integral += CDM["ki"] * T * (rn - yn)
        expected = integral - CDM["kp"] * yn - CDM["kd"] * (yn - y_prev) / T
        y_prev = yn
        got = ctrl.step(rn, yn).u
        assert math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-9)
    # and the integer PID law of hil.control.integer is the same law
    pid = Controller(make_pid(**CDM, period=T), wide(), T)
    pidk = Controller(make_pidk(**CDM, k=1.0, period=T, memory=7), wide(), T)
    for rn, yn in zip(r, y, strict=True):
        assert math.isclose(pid.step(rn, yn).u, pidk.step(rn, yn).u, rel_tol=1e-12, abs_tol=1e-12)


def test_set_point_i_has_no_proportional_or_derivative_kick() -> None:
    """Ma & Hori Fig. 6: only the integral sees the setpoint step."""
    sp_i = Controller(make_pidk(**CDM, k=0.5, period=T, memory=100), wide(), T)
    err = Controller(make_pid(**CDM, period=T, setpoint_weighting="error"), wide(), T)
    u_i = sp_i.step(50.0, 0.0).u
    u_e = err.step(50.0, 0.0).u
    assert math.isclose(u_i, CDM["ki"] * T * 50.0, rel_tol=1e-12)
    assert math.isclose(
        u_e, CDM["ki"] * T * 50 + CDM["kp"] * 50 + CDM["kd"] * 50 / T, rel_tol=1e-12
    )


@pytest.mark.parametrize("k", [0.2, 0.5, 0.8])
def test_pidk_constant_cost_matches_short_memory_gl(k: float) -> None:
    a = Controller(make_pidk(**CDM, k=k, period=T, memory=1000), Limits.symmetric(3.84), T)
    b = Controller(
        make_pidk(**CDM, k=k, period=T, memory=1000, realisation="constant_cost"),
        Limits.symmetric(3.84),
        T,
    )
    ya, ua, _ = rigid_loop(a, np.full(3000, 50.0))
    yb, ub, _ = rigid_loop(b, np.full(3000, 50.0))
    # the operator error bound (1e-4 of the signal) carried through a stable loop
    assert np.max(np.abs(ua - ub)) < 1e-4 * np.max(np.abs(ua))


# -- FO-PI ---------------------------------------------------------------------------------


def _paper_fopi(**kw) -> Controller:
    return Controller(make_fopi(0.0016004, 0.044671, 0.95, T, **kw), Limits.symmetric(10.0), T)


def test_non_split_paper_approximant_leaves_the_predicted_error_and_split_removes_it() -> None:
    n = 40_000  # 40 s: the approximant's slowest pole is 0.318 rad/s (tau 3.1 s)
    r = np.full(n, 100.0)
    y_ns, _, _ = dc_motor_loop(_paper_fopi(realisation="crone1", split=False), r)
    num, den = fopi_rational(0.0016004, 0.044671, crone1(-0.95, 0.3, 30.0, 2))
    predicted = 100.0 / (1.0 + K_MOTOR * num[-1] / den[-1])  # 1/(1 + K C(0)), Tustin keeps C(0)
    assert math.isclose(100.0 - y_ns[-1], predicted, rel_tol=2e-3)
    assert 3.3 < predicted < 3.5  # the paper's 3.4 %
    y_s, _, _ = dc_motor_loop(_paper_fopi(realisation="crone1", split=True), r)
    assert abs(100.0 - y_s[-1]) < 1e-3


def _continuous_split_fopi_step(g, t: np.ndarray, r: float = 100.0) -> tuple:
    """The continuous closed loop C(s) = Kp + Ki G(s)/s (G approximating s^(1-alpha)) with
    K/(tau s + 1), written here as one state space: G as a cascade of first-order sections
    (s - z)/(s - p) = 1 + (p - z)/(s - p), then the integrator, then the plant. Returns
    (y, dy/dt) of scipy.signal.lsim's exact (matrix exponential) step response."""
    kp, ki = 0.0016004, 0.044671
    zs, ps = np.real(g.zeros), np.real(g.poles)
    n = ps.size
    ii, ip = n, n + 1  # integrator, plant
    a = np.zeros((n + 2, n + 2))
    b = np.zeros(n + 2)
    for i in range(n):  # section i's input: e plus the earlier sections' (p - z) x
        a[i, i] = ps[i]
        a[i, :i] = ps[:i] - zs[:i]
        a[i, ip] = -1.0  # e = r - y
        b[i] = r
    a[ii, :n] = ki * g.gain * (ps - zs)  # xi' = Ki G e
    a[ii, ip] = -ki * g.gain
    b[ii] = ki * g.gain * r
    a[ip, ii] = K_MOTOR / TAU_MOTOR  # tau y' = -y + K (Kp e + xi)
    a[ip, ip] = -(1.0 + K_MOTOR * kp) / TAU_MOTOR
    b[ip] = K_MOTOR * kp * r / TAU_MOTOR
    c = np.zeros((1, n + 2))
    c[0, ip] = 1.0
    sys = signal.StateSpace(a, b[:, None], c, np.zeros((1, 1)))
    _, y, x = signal.lsim(sys, np.ones(t.size), t)
    return y, (x @ a.T + b) @ c[0]


# the continuous reference of each realisation: the same rational approximant of s^0.05
# before Tustin; GL and its constant-cost form approximate s^0.05 itself, for which a wide
# Oustaloup (13 pairs over [1e-3, 1e4] rad/s, beyond the loop's 0.1 .. 100 rad/s and
# GL's own validity from 1/(L T) = 0.1 rad/s up) stands in
SPLIT_REFERENCE = {
    "crone1": lambda: crone1(0.05, 0.3, 30.0, 2),
    "oustaloup": lambda: oustaloup(0.05, 0.3, 30.0, 2),
    "gl": lambda: oustaloup(0.05, 1e-3, 1e4, 6),
    "constant_cost": lambda: oustaloup(0.05, 1e-3, 1e4, 6),
}


@pytest.mark.parametrize("realisation", REALISATIONS)
def test_split_fopi_has_zero_steady_state_error_for_every_realisation(realisation: str) -> None:
    y, _, _ = dc_motor_loop(
        _paper_fopi(realisation=realisation, split=True), np.full(30_000, 100.0)
    )
    # a true integrator at the end: the error tends to 0 (the GL ones converge slowest:
    # s^0.05 has a t^-1.05 tail)
    assert abs(100.0 - y[-1]) < 0.02
    # the transient (3 s) against scipy's continuous closed loop. Sampling at T: the
    # command is held (ZOH, half a period late) and the integrator includes the current
    # error (backward Euler, a period early), so the discrete loop is the continuous one
    # displaced in time by less than one period: |y_d - y_c| <= T max|dy_c/dt| (0.60 rad/s;
    # measured 0.30 at the steepest rise). Once the rise is over (t >= 1 s) what remains is
    # the O(w T) relative error of Tustin / GL on the slow creep, w ~ 10 rad/s the
    # crossover: <= 1e-2 of the remaining error (measured 0.04 .. 0.23 %).
    n = 3000
    t = np.arange(n) * T
    yc, dyc = _continuous_split_fopi_step(SPLIT_REFERENCE[realisation](), t)
    diff = np.abs(y[:n] - yc)
    assert diff.max() <= T * np.abs(dyc).max(), (diff.max(), T * np.abs(dyc).max())
    late = t >= 1.0
    assert diff[late].max() <= 1e-2 * np.abs(100.0 - yc[late]).max(), diff[late].max()
    assert 0.3 < np.abs(100.0 - yc[late]).max() < 2.0  # the creep is there to compare


# -- anti-windup: a saturated step with and without, per family ----------------------------


def _overshoot(ys: np.ndarray, r: float) -> float:
    return step_metrics(np.arange(ys.size) * T, ys, r).overshoot_setpoint_pct


FAST_W = 20.0  # a Dulf design at 20 rad/s: fast enough that a 100 rad/s step saturates at 0.6


def _fast_laws():
    kp1, ki1 = dulf_gains(K_MOTOR, TAU_MOTOR, FAST_W, 1.0, 0.95)  # alpha = 1: the integer PI
    kp, ki = dulf_gains(K_MOTOR, TAU_MOTOR, FAST_W, 0.95, 0.95)
    band = (FAST_W / 10, FAST_W * 10)
    return {
        "pi": lambda: make_pi(kp1, ki1, T),
        "fopi split crone1": lambda: make_fopi(kp, ki, 0.95, T, band=band),
        "fopi split gl": lambda: make_fopi(kp, ki, 0.95, T, realisation="gl", band=band),
        "fopi non-split crone1": lambda: make_fopi(kp, ki, 0.95, T, split=False, band=band),
        "fopi non-split gl": lambda: make_fopi(
            kp, ki, 0.95, T, realisation="gl", split=False, band=band
        ),
        "fopi non-split constant_cost": lambda: make_fopi(
            kp, ki, 0.95, T, realisation="constant_cost", split=False, band=band
        ),
    }


@pytest.mark.parametrize("family", list(_fast_laws()))
def test_anti_windup_on_a_saturated_step_dc_motor(family: str) -> None:
    make = _fast_laws()[family]
    r = np.full(6000, 100.0)
    over = {}
    for method in ("none", "back_calculation", "conditional"):
        ctrl = Controller(make(), Limits.symmetric(0.6, anti_windup=method), T)
        ys, _, sat = dc_motor_loop(ctrl, r)
        assert sat.any()  # the step does saturate
        over[method] = _overshoot(ys, 100.0)
    # without anti-windup the integral winds up while saturated: > 5 % overshoot
    # (measured about 14 %); with either scheme the overshoot is below 1 %
    assert over["none"] > 5.0, over
    assert over["back_calculation"] < 1.0 and over["conditional"] < 1.0, over


@pytest.mark.parametrize("k", [0.5, 1.0])
def test_anti_windup_on_a_saturated_step_pidk(k: float) -> None:
    r = np.full(3000, 50.0)
    over = {}
    for method in ("none", "back_calculation", "conditional"):
        ctrl = Controller(
            make_pidk(**CDM, k=k, period=T, memory=100),
            Limits.symmetric(1.0, anti_windup=method),
            T,
        )
        ys, _, _ = rigid_loop(ctrl, r)
        over[method] = _overshoot(ys, 50.0)
    # 1 Nm on 0.007 kg m^2 takes 0.35 s to 50 rad/s: the unprotected integral overshoots
    # by tens of % (measured 40 %), the protected ones by under 2 %
    assert over["none"] > 20.0, over
    assert over["back_calculation"] < 2.0 and over["conditional"] < 2.0, over


def test_drive_saturation_bit_stops_integration_in_the_command_direction() -> None:
    law = make_pi(0.0, 1.0, T)
    ctrl = Controller(law, Limits.symmetric(10.0), T)
    ctrl.step(1.0, 0.0)
    i0 = ctrl.step(1.0, 0.0).integral
    i1 = ctrl.step(1.0, 0.0, drive_saturated=True).integral
    assert i1 == i0  # positive command, positive error: frozen
    out = ctrl.step(-1.0, 0.0, drive_saturated=True)  # error pulls back out: integrates
    assert out.integral < i1 and out.saturated


def test_rate_limit_bounds_the_command_change() -> None:
    ctrl = Controller(make_pi(1.0, 0.0, T), Limits.symmetric(10.0, rate_per_s=100.0), T)
    us = [ctrl.step(5.0, 0.0).u for _ in range(60)]
    steps = np.diff([0.0, *us])
    assert np.all(np.abs(steps) <= 100.0 * T + 1e-12)
    assert math.isclose(us[-1], 5.0)  # reaches Kp e = 5 after 50 steps of 0.1


# -- bumpless switching --------------------------------------------------------------------


def test_bumpless_switch_between_laws_keeps_the_command_continuous() -> None:
    ctrl = Controller(make_pidk(**CDM, k=0.5, period=T, memory=100), Limits.symmetric(3.84), T)
    ys, us, _ = rigid_loop(ctrl, np.full(1500, 50.0))
    y = ys[-1] + T * us[-1] / J_RIGID
    u_before = us[-1]
    # a different law with different gains, mid-run
    ctrl.switch(make_pid(kp=1.5, ki=40.0, kd=0.0, period=T))
    u_after = ctrl.step(50.0, y).u
    fresh = Controller(make_pid(kp=1.5, ki=40.0, kd=0.0, period=T), Limits.symmetric(3.84), T)
    u_naive = fresh.step(50.0, y).u
    naive_jump = abs(u_naive - u_before)
    assert naive_jump > 1.0  # a cold start of the new law would jump by > 1 Nm
    # continuity: the jump is one step's integral increment Ki T e, not a bump
    assert abs(u_after - u_before) < 40.0 * T * abs(50.0 - y) + 1e-9


@pytest.mark.parametrize(
    "new",
    [
        {"type": "fopi", "realisation": "gl", "split": False, "memory_length": 1000},
        {"type": "fopi", "realisation": "crone1", "split": False},
        {"type": "fopi", "realisation": "constant_cost", "split": False, "memory_length": 5000},
        {"type": "fopi", "realisation": "oustaloup", "split": True},
        {"type": "pi"},
    ],
)
def test_bumpless_switch_from_config_on_the_dc_motor(new: dict) -> None:
    base = {
        "timing": {"cycle_mode": "synchronous"},
        "limits": {"output_max": 1.0},
        "controller": {"type": "fopi"},
    }
    ctrl = build_controller(parse_config(base))
    ys, us, _ = dc_motor_loop(ctrl, np.full(3000, 100.0))
    a = math.exp(-T / TAU_MOTOR)
    y = a * ys[-1] + K_MOTOR * (1 - a) * us[-1]
    switch_controller(ctrl, parse_config({**base, "controller": new}).controller)
    u_after = ctrl.step(100.0, y).u
    # the command moves by no more than the old law's own last step did, plus 1e-3
    assert abs(u_after - us[-1]) < abs(us[-1] - us[-2]) + 1e-3, (u_after, us[-1])


# -- faults and property tests -------------------------------------------------------------


def test_non_finite_inputs_hold_the_last_command_and_report_a_fault() -> None:
    ctrl = Controller(make_pidk(**CDM, k=0.5, period=T, memory=100), Limits.symmetric(3.84), T)
    for _ in range(10):
        good = ctrl.step(50.0, 10.0).copy()
    for bad in (math.nan, math.inf, -math.inf):
        out = ctrl.step(50.0, bad)
        assert out.fault and out.u == good.u and math.isfinite(out.integral)
        out = ctrl.step(bad, 10.0)
        assert out.fault and out.u == good.u
    out = ctrl.step(50.0, 10.0)
    assert not out.fault and math.isfinite(out.u)


LAW_MAKERS = {
    "pidk gl": lambda: make_pidk(**CDM, k=0.5, period=T, memory=50),
    "pidk cc": lambda: make_pidk(**CDM, k=0.8, period=T, memory=200, realisation="constant_cost"),
    "pid": lambda: make_pid(**CDM, period=T),
    "pi": lambda: make_pi(0.1, 5.0, T),
    "fopi split crone1": lambda: make_fopi(0.0016, 0.0447, 0.95, T),
    "fopi direct gl": lambda: make_fopi(
        0.0016, 0.0447, 0.95, T, realisation="gl", split=False, memory=64
    ),
    "fopi direct oustaloup": lambda: make_fopi(
        0.0016, 0.0447, 0.95, T, realisation="oustaloup", split=False
    ),
    "fopi direct cc": lambda: make_fopi(
        0.0016, 0.0447, 0.95, T, realisation="constant_cost", split=False, memory=300
    ),
}
finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300)
anything = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf))


@pytest.mark.parametrize("name", list(LAW_MAKERS))
@pytest.mark.parametrize("method", ["back_calculation", "conditional", "none"])
@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=st.lists(st.tuples(anything, anything, st.booleans()), min_size=1, max_size=60),
    rate=st.one_of(st.none(), st.floats(min_value=1e-3, max_value=1e6)),
)
def test_any_input_gives_a_finite_limited_command(name, method, data, rate) -> None:
    lim = Limits(upper=2.0, lower=-1.5, rate_per_s=rate, anti_windup=method)
    ctrl = Controller(LAW_MAKERS[name](), lim, T)
    prev = 0.0
    for r, y, ds in data:
        out = ctrl.step(r, y, drive_saturated=ds)
        assert math.isfinite(out.u) and -1.5 <= out.u <= 2.0
        if rate is not None:
            assert abs(out.u - prev) <= rate * T * (1 + 1e-9) + 1e-12
        if not (math.isfinite(r) and math.isfinite(y)):
            assert out.fault and out.u == prev
        prev = out.u


# the documented defaults (README, "hil config reference") of the keys a YAML may omit
PIDK_DEFAULTS = {"k": 1.0, "memory_length": 100, "realisation": "short_memory_gl"}
PIDK_OPERATOR = {"short_memory_gl": "GLOperator", "constant_cost": "ConstantCostOperator"}
FOPI_DEFAULTS = {
    "realisation": "crone1",
    "split": True,
    "approx_order": 2,
    "band_rad_s": [0.3, 30.0],
    "discretisation": "tustin",
    "prewarp_rad_s": None,
    "memory_length": 10000,
}


def _crone1_by_hand(nu: float, wb: float, wh: float, n: int):
    """Dulf's first-generation CRONE s^nu (nu >= 0), from the recursive ratios: corners
    w_i = wb sqrt(eta) (eta alpha)^i, zeros at w_i, poles at alpha w_i, |G(j1)| = 1.
    Returns G as a function of a complex s."""
    ratio = wh / wb
    al, eta = ratio ** (nu / n), ratio ** ((1 - nu) / n)
    w = [wb * math.sqrt(eta) * (eta * al) ** i for i in range(n)]

    def g0(s: complex) -> complex:
        return np.prod([(s + wi) / (s + al * wi) for wi in w])

    k = 1.0 / abs(g0(1j))
    return lambda s: k * g0(s)


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_config_builds_a_controller(path) -> None:
    """The built controller's gains, order, memory, period and limits are the YAML's (read
    here with yaml.safe_load, not through the config loader; omitted keys: the defaults)."""
    raw = yaml.safe_load(path.read_text())
    c, lim = raw["controller"], raw.get("limits", {})
    ctrl = build_controller(load_config(path))
    law = ctrl.law
    assert ctrl.period == raw.get("timing", {}).get("period_s", 0.001)
    assert ctrl.limits.upper == lim.get("output_max", 3.84)
    assert ctrl.limits.lower == (
        -ctrl.limits.upper if lim.get("output_min") is None else lim["output_min"]
    )
    aw = lim.get("anti_windup", {})
    assert ctrl.limits.anti_windup == aw.get("method", "back_calculation")
    assert ctrl.limits.tracking_gain == aw.get("tracking_gain")
    assert (law.kp, law.ki) == (c["kp"], c["ki"])
    if c["type"] == "pidk":
        c = {**PIDK_DEFAULTS, **c}
        assert law.kd == c["kd"] and law.period == ctrl.period
        assert not law.p_on_error and not law.d_on_error  # set-point-I
        op = law.deriv
        assert type(op).__name__ == PIDK_OPERATOR[c["realisation"]]
        assert op.a == c["k"] and op.memory == c["memory_length"] and op.period == ctrl.period
    elif c["type"] == "fopi":
        c = {**FOPI_DEFAULTS, **c}
        # the shipped FO-PIs are split CRONE/Tustin; a new config needs its own check here
        assert (c["realisation"], c["split"], c["discretisation"]) == ("crone1", True, "tustin")
        assert law.kd == 0.0 and law.p_on_error and law.deriv is None
        # the s^(1-alpha) stage: Tustin keeps the DC gain G(0) and has feedthrough G(2/T);
        # both depend on alpha, the order and the band
        g = _crone1_by_hand(1.0 - c["alpha"], *c["band_rad_s"], c["approx_order"])
        assert len(law.pre.sos) == math.ceil(c["approx_order"] / 2)
        assert math.isclose(law.pre.primed_gain, g(0.0).real, rel_tol=1e-9)
        assert math.isclose(law.pre.feedthrough, g(2.0 / ctrl.period).real, rel_tol=1e-9)
    elif c["type"] == "pi":  # Kessler's 1/(Ti s): P (if any) and I on the error, no D
        assert law.kd == 0.0 and law.p_on_error and law.deriv is None and law.pre is None
    else:
        raise AssertionError(f"no check for controller type {c['type']!r}: add one")
    out = ctrl.step(10.0, 0.0)
    assert math.isfinite(out.u) and not out.fault


def test_fopi_config_rejects_what_no_realisation_can_do() -> None:
    from hil.schema import ConfigError

    sync = {"timing": {"cycle_mode": "synchronous"}}
    with pytest.raises(ConfigError, match=r"controller\.band_rad_s.*0 < wb < wh"):
        parse_config({**sync, "controller": {"type": "fopi", "band_rad_s": [30.0, 0.3]}})
    with pytest.raises(ConfigError, match=r"controller\.alpha.*split: true"):
        parse_config({**sync, "controller": {"type": "fopi", "split": False, "alpha": 1.2}})
    # the split form handles alpha > 1: s^(1-alpha) is then a fractional integral of 0.2
    ctrl = build_controller(parse_config({**sync, "controller": {"type": "fopi", "alpha": 1.2}}))
    assert math.isfinite(ctrl.step(1.0, 0.0).u)
