"""Tests for mutants of hil/control/base.py, fopi.py, fractional.py, integer.py and pidk.py
that the other control tests let survive (`make mutation`, docs/testing.md).

Expected values come from the rules as the docstrings state them, written out here: the
non-split FO-PI's conditional rule (F's input is 0 while the previous step was limited in the
direction Ki e pushes) and its back-calculation (c = excess / d0 with Kt = 1/d0) against a
twin operator fed what the rule prescribes; the overflow path ("hold, and restart its
states": I = u - P - D); Grünwald-Letnikov sums written out with scipy's binomials; the
config schema's defaults for the laws' defaults. Each test builds its own objects (mutmut
attributes only what runs inside a test).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from scipy.special import binom

from hil.config import FopiConfig, PidkConfig
from hil.control.base import Controller, IntegralLaw
from hil.control.fopi import FopiDirectLaw, make_fopi, make_operator
from hil.control.fractional import (
    ConstantCostOperator,
    GLOperator,
    fit_gl_tail,
    gl_coefficients,
)
from hil.control.integer import make_pi, make_pid
from hil.control.limits import Limits
from hil.control.pidk import make_pidk

T = 1e-3
ALPHA = 0.8


def _default(cls, name: str):
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


def _gl_sum(a: float, period: float, xs: list[float], memory: int | None) -> float:
    """T^-a sum_{j<=min(n, L)} (-1)^j binom(a, j) x_{n-j}, newest sample first."""
    n = len(xs) if memory is None else min(len(xs), memory + 1)
    j = np.arange(n)
    return float(period ** (-a) * np.sum((-1.0) ** j * binom(a, j) * np.array(xs[:n])))


# -- Controller (base.py) ------------------------------------------------------------------


class _Recorder:
    """A law that records the calls Controller makes (the law interface of base.py)."""

    def __init__(self) -> None:
        self.integral = 0.0
        self.calls: list[str] = []

    def output(self, r: float, y: float) -> float:
        self.calls.append("output")
        return r - y

    def commit(self, excess: float, sat_dir: int) -> None:
        self.calls.append("commit")

    def reset(self) -> None:
        self.calls.append("reset")

    def initialise(self, u: float, r: float, y: float) -> None:
        self.calls.append(f"initialise {u} {r} {y}")

    def set_anti_windup(self, method: str, tracking_gain: float | None) -> None:
        pass


def test_switch_without_a_last_step_leaves_the_new_law_as_it_is() -> None:
    """No command has been sent (fresh, or after reset): nothing to continue from."""
    c = Controller(make_pi(0.5, 20.0, T), Limits.symmetric(10.0), T)
    new = _Recorder()
    c.switch(new)
    assert new.calls == []
    c.switch(make_pi(0.5, 20.0, T))
    c.step(2.0, 0.5)
    c.reset()
    new = _Recorder()
    c.switch(new)
    assert new.calls == []
    c.step(2.0, 0.5)
    new2 = _Recorder()
    c.switch(new2)
    assert new2.calls == [f"initialise {c.command} 2.0 0.5"]


def test_an_overflowing_law_holds_the_command_and_restarts_from_it() -> None:
    """Huge finite inputs overflow Ki T e: the step holds u (a fault, the drive's bit
    passed through) and the law restarts with I = u - Kp e (its output at that (r, y)
    without the overflowing increment is the held command)."""
    kp, ki = 0.5, 1e308
    c = Controller(make_pi(kp, ki, T), Limits.symmetric(10.0), T)
    u = c.step(1e-306, 0.0).u  # Ki T e = 1e-1
    assert u != 0.0
    for bit in (True, False):
        e = 1e4
        out = c.step(e, 0.0, drive_saturated=bit)
        assert out.fault is True and out.saturated is bit
        assert out.u == out.u_unlimited == u
        assert c.law.integral == u - kp * e
        assert out.integral == c.law.integral
    # the restarted law at e = 0: u_un = I + 0 = u - Kp e_last
    assert c.step(0.0, 0.0).u_unlimited == u - kp * 1e4


def test_an_overflow_whose_restart_is_not_finite_resets_the_law() -> None:
    c = Controller(make_pi(1e308, 1e308, T), Limits.symmetric(10.0), T)
    out = c.step(1e300, -1e300)  # e = inf: I = u - Kp e is not finite
    assert out.fault and out.u == 0.0
    assert c.law.integral == 0.0


def test_conditional_freezes_the_integral_limited_from_below() -> None:
    """Clamped at the lower limit, a negative increment would push further down: frozen;
    a positive one pulls out of the limit: integrated."""
    law = make_pi(0.0, 100.0, T)
    c = Controller(law, Limits(1.0, -1.0, anti_windup="conditional"), T)
    out = c.step(-20.0, 0.0)  # Ki T e = -2: clamped at -1
    assert out.u == -1.0 and out.saturated and law.integral == 0.0
    out = c.step(-20.0, 0.0)
    assert law.integral == 0.0
    out = c.step(5.0, 0.0)  # +0.5 pulls up, out of the limit
    assert law.integral == pytest.approx(T * 100.0 * 5.0, rel=1e-15)


def test_a_law_stepped_alone_defaults_to_back_calculation_with_kt_1_over_t() -> None:
    """The laws' own default (before any Controller sets one): back-calculation, Kt = 1/T
    for the integer integrator, Kt = 1/d0 for the non-split FO-PI."""
    law = IntegralLaw(0.0, 10.0, 0.0, T)
    law.output(1.0, 0.0)  # inc = T Ki e = 0.01
    law.commit(-0.25, 1)
    assert law.integral == pytest.approx(0.01 - 0.25, rel=1e-15)
    op = GLOperator(-ALPHA, T, 20)
    direct = FopiDirectLaw(0.0, 0.0, op)
    direct.output(0.0, 0.0)
    direct.commit(0.5, -1)  # c = 0.5 / d0: the next F input, F's feedthrough d0
    twin = GLOperator(-ALPHA, T, 20)
    twin.step(0.0)
    assert direct.output(0.0, 0.0) == twin.step(0.5 / op.feedthrough)


def test_an_integral_law_without_a_derivative_operator_has_no_d_term() -> None:
    """deriv=None: D = 0 whatever Kd, in the output and in the bumpless start."""
    law = IntegralLaw(0.5, 10.0, 3.0, T, p_on_error=True)
    assert law.output(2.0, 0.5) == 0.5 * 1.5 + T * 10.0 * 1.5
    law.initialise(1.0, 2.0, 0.5)
    assert law.integral == 1.0 - 0.5 * 1.5


# -- FopiDirectLaw (fopi.py) ---------------------------------------------------------------


def _direct(memory: int = 40, kp: float = 0.3, ki: float = 20.0):
    return make_fopi(kp, ki, ALPHA, T, realisation="gl", split=False, memory=memory)


def test_a_fresh_or_reset_non_split_fopi_is_at_rest() -> None:
    law = _direct()
    assert law.integral == 0.0
    c = Controller(law, Limits.symmetric(0.2), T)
    run = [(5.0, 0.01 * n) for n in range(60)]
    first = [c.step(r, y).copy() for r, y in run]
    assert any(o.saturated for o in first)
    law.reset()
    assert law.integral == 0.0
    c.reset()
    again = [c.step(r, y).copy() for r, y in run]
    assert [(o.u, o.u_unlimited, o.integral) for o in again] == [
        (o.u, o.u_unlimited, o.integral) for o in first
    ]


@pytest.mark.parametrize("reset", [False, True])
def test_non_split_fopi_conditional_rule_against_a_twin_operator(reset: bool) -> None:
    """F's input is Ki e, or 0 while the previous step was limited in the direction Ki e
    pushes (u < u_un: from above, u > u_un: from below); the twin GL operator is fed that."""
    kp, ki, memory = 0.3, 20.0, 40
    law = _direct(memory, kp, ki)
    c = Controller(law, Limits(0.4, -0.3, anti_windup="conditional"), T)
    if reset:  # a used law, reset: the same run as a fresh one
        for n in range(50):
            c.step(9.0, -0.1 * n)
        c.reset()
    twin = GLOperator(-ALPHA, T, memory)
    prev = 0
    frozen = 0
    for n in range(300):
        r = 10.0 if n < 120 else (0.02 if n < 200 else -10.0)
        y = 0.0
        e = r - y
        v = ki * e
        if prev != 0 and (v > 0) == (prev > 0):
            v = 0.0
            frozen += 1
        want_i = twin.step(v)
        out = c.step(r, y)
        assert out.integral == want_i, n
        u_un = kp * e + want_i
        assert out.u_unlimited == u_un
        prev = 1 if u_un > 0.4 else (-1 if u_un < -0.3 else 0)
    assert frozen > 100


def test_non_split_fopi_back_calculation_of_an_excess_of_exactly_one() -> None:
    """Kp = 1, Ki = 0: u_un = e; clamped at -1 with e = -2 the excess is exactly 1, and the
    next F input is c = 1/d0: I = d0 c = 1 (to rounding), u_un = -2 + 1."""
    law = make_fopi(1.0, 0.0, ALPHA, T, realisation="gl", split=False, memory=30)
    c = Controller(law, Limits(1.0, -1.0), T)
    out = c.step(-2.0, 0.0)
    assert (out.u, out.u_unlimited) == (-1.0, -2.0)
    out = c.step(-2.0, 0.0)
    assert out.integral == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("anti_windup", ["back_calculation", "conditional"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_bumpless_switch_to_a_non_split_fopi_with_kp(anti_windup: str, sign: float) -> None:
    """fopi.py: F's history is primed at c so that F's next output, with its own new input
    Ki e, is u - Kp e: the first output at the same (r, y) is the old command, whatever the
    anti-windup."""
    kp, ki, memory = 0.7, 15.0, 60
    lim = Limits(5.0, -5.0, anti_windup=anti_windup)
    c = Controller(make_pi(0.2, 30.0, T), lim, T)
    r, y = sign * 2.0, sign * 0.5
    for _ in range(20):
        c.step(r, y)
    u = c.command
    new = _direct(memory, kp, ki)
    c.switch(new)
    out = c.step(r, y)
    assert out.u == pytest.approx(u, rel=1e-12, abs=1e-12)
    assert out.u_unlimited - kp * (r - y) == pytest.approx(u - kp * (r - y), rel=1e-12)


def test_bumpless_switch_to_a_memoryless_non_split_fopi() -> None:
    """alpha = 0 (C = Kp + Ki, a P law): F = identity, primed gain = feedthrough = 1; the
    start cannot divide by g - d0 = 0 and the first output is Kp e + Ki e."""
    law = make_fopi(0.5, 2.0, 0.0, T, realisation="gl", split=False, memory=10)
    assert law.op.primed_gain == law.op.feedthrough == 1.0
    c = Controller(make_pi(0.2, 30.0, T), Limits.symmetric(50.0), T)
    for _ in range(10):
        c.step(3.0, 1.0)
    c.switch(law)
    assert c.step(3.0, 1.0).u == 0.5 * 2.0 + 2.0 * 2.0


def test_non_split_fopi_freezes_under_a_rate_limit_with_back_calculation() -> None:
    """The rule of base.py: rate limiting and the drive's bit use the conditional rule under
    back-calculation too; the split form (IntegralLaw) does, so must the non-split one."""
    law = _direct(50, 0.0, 10.0)
    c = Controller(law, Limits(100.0, -100.0, rate_per_s=1.0), T)
    outs = [c.step(10.0, 0.0).copy() for _ in range(6)]
    assert all(o.saturated for o in outs)  # rate-limited from the first step
    # frozen: after the first (limited) step F's input is 0, not Ki*e: a second operator fed
    # [Ki*e, 0, 0, ...] gives the same I term (a fractional integrator's output still moves
    # with its memory when its input is 0, so the I term is not constant)
    ref = _direct(50, 0.0, 10.0).op
    want = [ref.step(10.0 * 10.0)] + [ref.step(0.0) for _ in range(5)]
    assert [o.integral for o in outs] == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_operators_take_the_memory_they_are_given_and_the_schema_defaults() -> None:
    for realisation in ("gl", "constant_cost"):
        assert make_operator(-ALPHA, T, realisation, memory=500).memory == 500
        split = make_fopi(0.1, 1.0, ALPHA, T, realisation=realisation)
        assert split.pre.memory == _default(FopiConfig, "memory_length") == 10000
    pidk = make_pidk(0.5, 72.0, -0.003, 0.5, T)
    assert pidk.deriv.memory == _default(PidkConfig, "memory_length") == 100


def test_constant_cost_pidk_follows_the_short_memory_pidk_of_the_same_memory() -> None:
    """The README's constant-cost error (1e-5 relative) against GL at L = 100."""
    memory = 100
    laws = [
        make_pidk(0.5, 72.0, -0.003, 0.5, T, memory=memory, realisation=rz)
        for rz in ("short_memory_gl", "constant_cost")
    ]
    assert laws[1].deriv.memory == memory
    ctrls = [Controller(law, Limits.symmetric(1e3), T) for law in laws]
    for n in range(400):
        y = math.sin(0.03 * n) + 0.01 * n
        a, b = (c.step(1.0, y).u for c in ctrls)
        assert a == pytest.approx(b, rel=1e-5, abs=1e-9), n


def test_a_pid_derivative_is_the_backward_difference_with_one_past_sample() -> None:
    """integer.py: GL D^1 with L = 1 (O(1) per step, not a growing full memory)."""
    for weighting in ("set_point_i", "error"):
        law = make_pid(0.5, 10.0, 0.01, T, setpoint_weighting=weighting)
        assert law.deriv.memory == 1
        assert list(law.deriv._coef) == [1.0 / T, -1.0 / T]


# -- fractional.py -------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [GLOperator, ConstantCostOperator])
@pytest.mark.parametrize("period", [0.0, -T, math.nan, math.inf])
def test_a_bad_period_is_refused(cls, period) -> None:
    with pytest.raises(ValueError, match="period must be > 0"):
        cls(0.5, period, 100)


def test_constant_cost_refuses_a_memory_below_one() -> None:
    with pytest.raises(ValueError, match="memory must be >= 1 sample or None, got 0"):
        ConstantCostOperator(0.5, T, 0)


def test_gl_coefficients_of_no_past_samples() -> None:
    assert list(gl_coefficients(0.5, 0)) == [1.0]
    with pytest.raises(ValueError, match="n must be >= 0, got -1"):
        gl_coefficients(0.5, -1)


@pytest.mark.parametrize("memory", [100, None])
def test_constant_cost_of_order_zero_is_the_identity(memory) -> None:
    op = ConstantCostOperator(0.0, T, memory)
    assert op.n_exponentials == 0 and op.fit_error == 0.0
    for x in (1.0, -2.5, 3.25, 0.0, 7.0):
        assert op.step(x) == x


def test_constant_cost_of_an_integer_order_up_to_the_exact_head_is_exact() -> None:
    """a = J0 = 16: the weights binom(16, j) end within the head, no tail is fitted."""
    period = 0.5
    op = ConstantCostOperator(16.0, period, 200)
    assert op.exact_terms == 16 and op.n_exponentials == 0 and op.fit_error == 0.0
    rng = np.random.default_rng(3)
    xs: list[float] = []
    for x in rng.standard_normal(40):
        xs.insert(0, float(x))
        want = _gl_sum(16.0, period, xs, 200)
        assert op.step(float(x)) == pytest.approx(want, rel=1e-9, abs=1e-9 * 2**16)


@pytest.mark.parametrize("memory", [1, 5, 16, 17])
def test_constant_cost_with_a_memory_near_the_exact_head(memory) -> None:
    """L <= J0: the head alone is the whole memory; L = J0 + 1: one tail weight. Against the
    GL sum, plain and after prime."""
    a = 0.5
    op = ConstantCostOperator(a, T, memory)
    assert op.exact_terms == min(16, memory)
    rng = np.random.default_rng(memory)
    xs: list[float] = []
    for x in rng.standard_normal(3 * memory + 20):
        xs.insert(0, float(x))
        want = _gl_sum(a, T, xs, memory)
        assert op.step(float(x)) == pytest.approx(want, rel=1e-5, abs=1e-5 * T**-a), len(xs)
    op.prime(2.0)
    want = _gl_sum(a, T, [2.0] * (memory + 1), memory)
    assert op.step(2.0) == pytest.approx(want, rel=1e-5)


def test_constant_cost_defaults_are_the_documented_ones() -> None:
    """memory 10 000 (the FO-PI schema's default), 16 exact terms, tol 1e-6 met, and the
    full-memory fit to horizon 1e8 samples."""
    op = ConstantCostOperator(-0.5, T)
    assert op.memory == 10000 and op.exact_terms == 16 and op.tol == 1e-6
    assert op.fit_error <= op.tol
    full = ConstantCostOperator(-0.5, T, None)
    r, w, err = fit_gl_tail(-0.5, 16, None, tol=1e-6, horizon=1e8)
    assert np.array_equal(full.rates, r) and full.fit_error == err


def test_constant_cost_passes_tol_and_horizon_to_the_fit() -> None:
    loose = ConstantCostOperator(-0.5, T, 5000, tol=1e-3)
    assert loose.tol == 1e-3 and loose.fit_error <= 1e-3
    r, w, err = fit_gl_tail(-0.5, 16, 5000, tol=1e-3)
    assert np.array_equal(loose.rates, r) and loose.fit_error == err
    short = ConstantCostOperator(-0.5, T, None, horizon=1e5)
    r, w, err = fit_gl_tail(-0.5, 16, None, horizon=1e5)
    assert np.array_equal(short.rates, r) and short.fit_error == err


@pytest.mark.parametrize("memory", [1000, None])
def test_priming_a_constant_cost_operator_warns_of_nothing(memory) -> None:
    """prime() sums r^i through expm1; the rate r = 1 (finite memory) is 0/0 there, taken
    from the other branch without a numpy warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        op = ConstantCostOperator(-0.5, T, memory)
        op.prime(1.0)
        assert math.isfinite(op.step(1.0))
