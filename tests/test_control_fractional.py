"""Grünwald-Letnikov operators and the constant-cost form, against closed forms and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import fftconvolve
from scipy.special import binom, gamma, gammaln

from bench.bench_control import (
    cc_error,
    chirp_signal,
    emulator_speed_record,
    gl_reference,
    step_signal,
)
from hil.control.fractional import (
    PRIME_LENGTH,
    ConstantCostOperator,
    GLOperator,
    gl_coefficients,
    gl_coefficients_closed,
)

ORDERS = (0.2, 0.5, 0.8, -0.95)


@pytest.mark.parametrize("a", [0.2, 0.5, 0.8, -0.95, 1.0, 1.5, 2.0, -0.5, 0.05])
def test_gl_coefficients_are_signed_binomials(a: float) -> None:
    j = np.arange(60)
    expected = (-1.0) ** j * binom(a, j)
    # the recursion and scipy's binom are independent; both are exact to rounding
    np.testing.assert_allclose(gl_coefficients(a, 59), expected, rtol=1e-11, atol=1e-14)


def test_gl_coefficients_of_integer_orders() -> None:
    # D^1: backward difference; D^2: second difference; D^-1: running sum (rectangle rule)
    np.testing.assert_array_equal(gl_coefficients(1.0, 4), [1, -1, 0, 0, 0])
    np.testing.assert_array_equal(gl_coefficients(2.0, 4), [1, -2, 1, 0, 0])
    np.testing.assert_array_equal(gl_coefficients(-1.0, 4), [1, 1, 1, 1, 1])


@pytest.mark.parametrize("a", ORDERS)
def test_closed_form_weights_match_recursion_for_large_j(a: float) -> None:
    c = gl_coefficients(a, 5000)
    j = np.arange(1, 5001)
    # exp(gammaln(j-a) - gammaln(j+1)): gammaln(5000) ~ 3.8e4 carries ~4e-12 absolute
    # rounding, i.e. that much relative error after exp; the recursion adds ~j ulp
    np.testing.assert_allclose(gl_coefficients_closed(a, j), c[1:], rtol=1e-10)


def _rl(a: float, power: int, t: float) -> float:
    """Riemann-Liouville D^a of t^power at t (from 0): Gamma(p+1)/Gamma(p+1-a) t^(p-a)."""
    return gamma(power + 1) / gamma(power + 1 - a) * t ** (power - a)


@pytest.mark.parametrize("a", [0.5, 0.2, 0.8, -0.5])
@pytest.mark.parametrize("power", [1, 2])
def test_full_memory_gl_converges_to_riemann_liouville_first_order(a: float, power: int) -> None:
    errs = []
    for n in (100, 200, 400):  # T = 1/n, evaluate at t = 1
        T = 1.0 / n
        op = GLOperator(a, T, None)
        y = 0.0
        for i in range(n + 1):
            y = op.step((i * T) ** power)
        errs.append(abs(y - _rl(a, power, 1.0)))
    # GL is first order in T: halving T halves the error (ratio 2 +- 10 %)
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 1.8 < r1 < 2.2 and 1.8 < r2 < 2.2, errs
    assert errs[-1] < 0.02 * abs(_rl(a, power, 1.0))


def _constant_sum(a: float, m: int) -> float:
    """sum_{j=0}^{m} c_j^(a) = (-1)^m binom(a - 1, m) = Gamma(m+1-a)/(Gamma(1-a) Gamma(m+1)),
    through log-gamma (independent of the recursion and of the operator's dot product)."""
    return math.exp(gammaln(m + 1 - a) - gammaln(1 - a) - gammaln(m + 1))


@pytest.mark.parametrize("a", [0.2, 0.5, 0.8])
@pytest.mark.parametrize("L", [100, 1000, 10000])
def test_short_memory_bias_on_constant(a: float, L: int) -> None:
    T = 1e-3
    op = GLOperator(a, T, L)
    ys = [op.step(1.0) for _ in range(L + 5)]
    # the exact finite sums: T^-a sum_{j<=n} c_j while the memory fills (n < L), then
    # T^-a sum_{j<=L} c_j for ever: the short memory keeps a constant bias where the exact
    # D^a of a constant decays to 0. Rounding: L products of O(1) terms that nearly cancel
    # (the sum is L^-a/Gamma(1-a) of terms up to 1): ~L eps L^a, below 1e-10 here
    for n in (0, 1, L // 2, L - 1):
        assert math.isclose(ys[n], T ** (-a) * _constant_sum(a, n), rel_tol=1e-10), n
    exact = T ** (-a) * _constant_sum(a, L)
    for y in ys[L:]:
        assert math.isclose(y, exact, rel_tol=1e-10), (y, exact)
    # and the asymptote L^-a/Gamma(1-a) it tends to (1 + O(1/L)): far from 0
    assert abs(exact / (T ** (-a) * L ** (-a) / gamma(1 - a)) - 1) < 1.0 / L
    if L > 1000:
        return  # the full-memory comparison is O(n^2): done for the shorter memories
    full = GLOperator(a, T, None)
    n = 5 * L
    for _ in range(n):
        yf = full.step(1.0)
    # the full memory keeps decaying like the exact D^a 1 = t^-a/Gamma(1-a): its n-th
    # output is the whole sum up to n - 1, below the short memory's bias
    assert math.isclose(yf, T ** (-a) * _constant_sum(a, n - 1), rel_tol=1e-10)
    assert yf < exact * 5 ** (-a) * (1 + 1.0 / L)


@pytest.mark.parametrize("L", [5, 100, None])
def test_streaming_gl_equals_direct_convolution(L: int | None) -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=900)  # > 2(L+1): the ring buffer wraps several times
    op = GLOperator(0.5, 1e-3, L)
    y = np.array([op.step(v) for v in x])
    ref = gl_reference(0.5, L, x)
    np.testing.assert_allclose(y, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


@pytest.fixture(scope="module")
def signals() -> dict[str, np.ndarray]:
    n = 25_000  # longer than L = 10 000: the sliding-window correction is exercised
    return {
        "step": step_signal(n),
        "chirp": chirp_signal(n),
        "emulator": emulator_speed_record(n),
    }


@pytest.mark.parametrize("a", ORDERS)
@pytest.mark.parametrize("L", [1000, 10000])
def test_constant_cost_error_against_gl_same_memory(a: float, L: int, signals) -> None:
    op = ConstantCostOperator(a, 1e-3, L)
    assert op.n_exponentials > 0
    for name, x in signals.items():
        err = cc_error(op, x)
        # the README's claim, max|y - y_ref| / max|y_ref| <= 1e-5 (the issue asked 1e-4;
        # measured worst 4.7e-6, a = -0.95, L = 1000, the emulator record); a wrong
        # window correction or fit shows as 1e-2 .. 1
        assert err <= 1e-5, (name, err)


@pytest.mark.parametrize("a", [0.5, -0.95])
def test_constant_cost_full_memory(a: float, signals) -> None:
    op = ConstantCostOperator(a, 1e-3, None)
    x = signals["chirp"][:8000]
    assert cc_error(op, x) <= 1e-5  # the README's claim (measured 6.1e-7 at a = -0.95)


def test_cost_structure_does_not_grow_with_memory() -> None:
    ms = [ConstantCostOperator(0.5, 1e-3, L).n_exponentials for L in (1000, 10_000, 100_000)]
    # state count grows like log(L) (geometric grid of decay rates), never like L
    assert max(ms) < 60 and ms[-1] - ms[0] < 20


@pytest.mark.parametrize("L", [50, 1000, None])
@pytest.mark.parametrize("cls", [GLOperator, ConstantCostOperator])
def test_prime_is_a_constant_history(cls, L) -> None:
    """prime(c) then any input equals running the operator on c...c (the memory) first."""
    T = 1e-3
    a = 0.5 if cls is GLOperator else -0.95
    hist = (L if L is not None else PRIME_LENGTH) + (1 if L is not None else 0)
    rng = np.random.default_rng(3)
    x = rng.normal(size=300)
    primed = cls(a, T, L)
    primed.prime(2.0)
    y = np.array([primed.step(v) for v in x])
    ref = gl_reference(a, L, np.concatenate([np.full(hist, 2.0), x]), T)[hist:]
    # finite L: the history is "constant forever", so hist = L + 1 samples is enough
    np.testing.assert_allclose(y, ref, rtol=2e-5, atol=2e-5 * np.max(np.abs(ref)))
    primed.prime(1.0)
    assert math.isclose(primed.step(1.0), primed.primed_gain, rel_tol=1e-12)


def test_integer_order_constant_cost_is_the_backward_difference() -> None:
    op = ConstantCostOperator(1.0, 1e-3, 10_000)
    assert op.n_exponentials == 0
    x = np.random.default_rng(1).normal(size=50)
    y = [op.step(v) for v in x]
    np.testing.assert_allclose(y[1:], np.diff(x) / 1e-3, rtol=1e-12)


def test_gl_reference_is_independent_of_the_streaming_code() -> None:
    # the reference used above: FFT convolution; check it once against a plain sum
    x = np.random.default_rng(2).normal(size=64)
    c = gl_coefficients(-0.95, 63) * 1e-3**0.95
    plain = [sum(c[j] * x[n - j] for j in range(n + 1)) for n in range(64)]
    np.testing.assert_allclose(gl_reference(-0.95, None, x), plain, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(fftconvolve(x, c)[:64], plain, rtol=1e-10, atol=1e-14)
