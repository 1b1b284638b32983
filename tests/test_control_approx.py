"""Oustaloup and CRONE approximations, their discretisation, and the paper's approximant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from hil.control.approx import (
    SosFilter,
    approximation_error,
    band_grid,
    crone1,
    discretise,
    exact_response,
    fopi_rational,
    gl_response,
    oustaloup,
)


def test_paper_second_order_approximant_is_crone1_not_oustaloup() -> None:
    """docs/papers.md: Dulf's (0.0034s^2 + 0.0627s + 0.1488)/(s^2 + 3.4955s + 1.0098) is the
    first-generation CRONE form (2 pairs over [0.3, 30] for Ki s^-0.95, |G(j1)| = 1, plus
    Kp), although the paper calls it Oustaloup's."""
    num, den = fopi_rational(0.0016004, 0.044671, crone1(-0.95, 0.3, 30.0, 2))
    # to the printed digits: half a unit in the last printed place
    np.testing.assert_allclose(num, [0.0034, 0.0627, 0.1488], atol=0.00005)
    np.testing.assert_allclose(den, [1.0, 3.4955, 1.0098], atol=0.00005)
    # Oustaloup's formula gives 2N+1 pairs: odd orders only, never this second-order form
    for n in (1, 2):
        o_num, o_den = oustaloup(-0.95, 0.3, 30.0, n).tf()
        assert len(o_den) - 1 == 2 * n + 1


def test_paper_approximant_leaves_the_stated_steady_state_error() -> None:
    # DC gain 0.1488/1.0098 with the plant gain 194: 1/(1 + 194*0.14736) = 3.4 % (docs/papers.md)
    num, den = fopi_rational(0.0016004, 0.044671, crone1(-0.95, 0.3, 30.0, 2))
    dc = num[-1] / den[-1]
    # the DC gain by hand from the CRONE recursion (docs/papers.md): ratio = wh/wb = 100,
    # alpha = ratio^(nu/n), eta = ratio^((1-nu)/n), corners w_i = wb sqrt(eta) (eta alpha)^i;
    # s^-nu has poles at w_i, zeros at alpha w_i, gain for |G(j1)| = 1, so G(0) = k alpha^n
    nu, n = 0.95, 2
    al, eta = 100.0 ** (nu / n), 100.0 ** ((1 - nu) / n)
    w = [0.3 * math.sqrt(eta) * (eta * al) ** i for i in range(n)]
    k = 1.0 / abs(np.prod([(1j + al * wi) / (1j + wi) for wi in w]))
    assert math.isclose(dc, 0.0016004 + 0.044671 * k * al**n, rel_tol=1e-12)
    # the paper's printed approximant: 0.1488/1.0098 = 0.14736, to its 4 digits
    assert math.isclose(dc, 0.1488 / 1.0098, rel_tol=1e-3)
    assert math.isclose(100.0 / (1.0 + 194.0 * dc), 3.4, abs_tol=0.05)


@pytest.mark.parametrize("a", [0.5, -0.95, 0.05, -0.5])
def test_oustaloup_error_inside_the_band(a: float) -> None:
    g = oustaloup(a, 1e-2, 1e3, 4)
    w = band_grid(1e-1, 1e2)  # one decade inside each edge
    e = approximation_error(a, g.response(w), w, g.dc_gain)
    # ripple: < 0.05 dB with 9 pairs over 5 decades; phase: the band edges' pull one decade
    # inside is |a| * atan(0.1) = |a| * 5.7 deg, plus ripple
    assert e.max_mag_db < 0.05
    assert e.max_phase_deg < abs(a) * 5.8 + 0.3
    centre = np.array([math.sqrt(1e-2 * 1e3)])
    ratio = g.response(centre)[0] / exact_response(a, centre)[0]
    assert abs(20 * math.log10(abs(ratio))) < 0.05 and abs(math.degrees(np.angle(ratio))) < 0.5


def test_oustaloup_ripple_shrinks_with_order() -> None:
    w = band_grid(1e-1, 1e2)
    errs = [
        approximation_error(0.5, oustaloup(0.5, 1e-2, 1e3, n).response(w), w, 0).max_mag_db
        for n in (1, 2, 4)
    ]
    assert errs[0] > errs[1] > errs[2]


@pytest.mark.parametrize("a", [-0.95, 0.05, 0.5])
def test_crone1_unit_magnitude_at_1_rad_s_and_slope(a: float) -> None:
    g = crone1(a, 0.3, 30.0, 2)
    assert math.isclose(abs(g.response(np.array([1.0]))[0]), 1.0, rel_tol=1e-12)
    # a higher order over the same band tracks (jw)^a at the band's centre
    g8 = crone1(a, 0.01, 100.0, 8)
    w = np.array([1.0])
    ratio = g8.response(w)[0] / exact_response(a, w)[0]
    # each band edge two decades away pulls the phase by |a| atan(0.01) (0.54 deg at 0.95)
    edge_pull = 2 * abs(a) * math.degrees(math.atan(0.01))
    assert abs(20 * math.log10(abs(ratio))) < 0.1
    assert abs(math.degrees(np.angle(ratio))) < edge_pull + 0.2


def test_rational_approximations_reject_orders_outside_the_unit_interval() -> None:
    with pytest.raises(ValueError, match="split form"):
        crone1(-1.2, 0.3, 30.0, 2)
    with pytest.raises(ValueError, match="band"):
        oustaloup(0.5, 30.0, 0.3, 2)


@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_sos_filter_steps_like_scipy(method: str) -> None:
    sos = discretise(oustaloup(-0.95, 0.3, 30.0, 2), 1e-3, method)
    x = np.random.default_rng(0).normal(size=500)
    f = SosFilter(sos)
    y = [f.step(v) for v in x]
    np.testing.assert_allclose(y, signal.sosfilt(sos, x), rtol=1e-10, atol=1e-12)


def test_tustin_keeps_low_frequencies_and_prewarp_is_exact_at_its_frequency() -> None:
    g = crone1(-0.95, 0.3, 30.0, 2)
    T = 1e-3
    sos = discretise(g, T, "tustin")
    w = band_grid(0.1, 30.0)
    _, h = signal.sosfreqz(sos, worN=w * T)
    # Tustin warps w to (2/T) tan(wT/2): at 30 rad/s and T = 1 ms that is 7.5e-5 relative
    np.testing.assert_allclose(h, g.response(w), rtol=1e-3)
    w0 = 300.0
    sos_p = discretise(g, T, "tustin", prewarp=w0)
    _, hp = signal.sosfreqz(sos_p, worN=np.array([w0 * T]))
    assert abs(hp[0] / g.response(np.array([w0]))[0] - 1) < 1e-9


@pytest.mark.parametrize(
    "g",
    [crone1(-0.95, 0.3, 30.0, 2), oustaloup(-0.95, 0.3, 30.0, 2), oustaloup(0.05, 0.01, 300.0, 3)],
    ids=["crone1 2", "oustaloup 5 pairs", "oustaloup 7 pairs"],
)
def test_zoh_is_exact_for_a_step_input(g) -> None:
    T = 1e-3
    f = SosFilter(discretise(g, T, "zoh"))
    n = 3000
    y = np.array([f.step(1.0) for _ in range(n)])
    t, ys = signal.step((g.zeros, g.poles, g.gain), T=np.arange(n) * T)
    # ZOH samples the continuous step response exactly (up to rounding; scipy's continuous
    # simulation is the independent side). Polynomial-based ZOH missed this by 11 % at DC.
    np.testing.assert_allclose(y, ys, rtol=1e-6, atol=1e-9 * np.max(np.abs(ys)))


def test_sos_prime_is_its_steady_state() -> None:
    f = SosFilter(discretise(crone1(-0.95, 0.3, 30.0, 2), 1e-3, "tustin"))
    f.prime(2.0)
    ys = [f.step(2.0) for _ in range(100)]
    num, den = crone1(-0.95, 0.3, 30.0, 2).tf()
    # Tustin maps s = 0 to z = 1: the discrete DC gain is the continuous one
    np.testing.assert_allclose(ys, 2.0 * num[-1] / den[-1], rtol=1e-9)
    assert math.isclose(f.primed_gain, num[-1] / den[-1], rel_tol=1e-9)


def test_gl_response_tends_to_the_exact_operator() -> None:
    T = 1e-3
    w = np.array([1.0, 10.0])
    h = gl_response(0.5, w, T, 100_000)
    # GL is first order: the relative error is about a*w*T/2 at low frequency, plus the
    # truncation at L/T = 1e5 (1e2 s), negligible above 1 rad/s
    np.testing.assert_allclose(h, exact_response(0.5, w), rtol=0.01)


def test_realisation_table_gl_error_shrinks_with_memory() -> None:
    from hil.control.fopi import compare_realisations

    def gl_err(L: int):
        return dict(compare_realisations(-0.95, 1e-3, memory=L, n_freq=60))[f"gl L/T={L}"]

    # the short memory cuts the integral's kernel, whose weights decay only as j^-0.05: the
    # error shrinks with L, but slowly (truncation ~ (L w T)^-0.05); measured 77 -> 62 deg
    e1, e10 = gl_err(1000), gl_err(10_000)
    assert e1.max_phase_deg > e10.max_phase_deg + 10.0
    # the magnitude peak is the first dip of the truncation ripple, at w = 2 pi / (L T): its
    # depth depends on L w T only, so both memories give the same peak (18.70 dB), found by
    # refinement (hil.control.fopi.peak_error); a coarse grid saw a spurious ordering
    assert math.isclose(e1.max_mag_db, e10.max_mag_db, abs_tol=1e-3)
