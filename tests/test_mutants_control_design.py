"""Tests for mutants of hil/control/ (design, approx, fractional, fopi, Controller.step) that
tests/test_control_*.py let survive.

Found by `make mutation` (docs/testing.md). Expected values are closed forms (the module doc's
formulas, alpha_min = 1 - (2/pi) atan(w T), a loop L = w0/(j w) e^(-j w T) whose crossover is
w0 and phase margin 90 deg - w0 T), the approximants' error computed here with numpy against
(j w)^-alpha, or the documented keys of `hil design`'s JSON.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.control import approx
from hil.control.design import (
    DesignError,
    cdm_pid,
    design_fopi,
    dulf_gains,
    kessler_pi,
    loop_margins,
)

K, TAU = 194.0, 0.06025
DESIGN_KEYS = {
    "kp",
    "ki",
    "alpha",
    "alpha_min",
    "design_frequency_rad_s",
    "k",
    "phase_margin_deg",
    "gain_crossover_rad_s",
}
APPROX_KEYS = {
    "kind",
    "order",
    "band_rad_s",
    "num",
    "den",
    "phase_margin_deg",
    "gain_crossover_rad_s",
    "dc_gain",
    "steady_state_error_pct",
    "s_alpha_error",
}


def _alpha_min(w: float) -> float:
    return 1.0 - 2.0 / math.pi * math.atan(w * TAU)


@pytest.mark.parametrize("w", [0.5, 3.0])
def test_design_fields_and_its_dict_without_an_approximant(w) -> None:
    alpha, k = 0.99, 0.9  # alpha_min(0.5 rad/s) = 0.98
    d = design_fopi(K, TAU, w, k, alpha)
    assert (d.alpha, d.wgc, d.k) == (alpha, w, k)
    assert math.isclose(d.alpha_min, _alpha_min(w), rel_tol=1e-12)
    assert d.approx is None
    out = d.as_dict()
    assert set(out) == DESIGN_KEYS
    assert (out["kp"], out["ki"]) == dulf_gains(K, TAU, w, alpha, k)
    assert (out["alpha"], out["design_frequency_rad_s"], out["k"]) == (alpha, w, k)
    assert out["alpha_min"] == d.alpha_min
    assert out["phase_margin_deg"] == d.margins.phase_margin_deg
    assert out["gain_crossover_rad_s"] == d.margins.gain_crossover_rad_s


@pytest.mark.parametrize("kind", ["crone1", "oustaloup"])
def test_each_approximant_over_the_default_and_a_given_band(kind) -> None:
    w, alpha, k = 3.0, 0.95, 0.95
    for band, order in ((None, None), ((0.2, 40.0), 3)):
        kw = {} if order is None else {"order": order}
        d = design_fopi(K, TAU, w, k, alpha, approx_kind=kind, band=band, **kw)
        a = d.approx
        assert set(a) == APPROX_KEYS and d.as_dict()["approx"] is a
        wb, wh = band if band is not None else (w / 10.0, 10.0 * w)  # the paper's band
        n = 2 if order is None else order  # the documented default order is 2
        assert (a["kind"], a["order"], a["band_rad_s"]) == (kind, n, [wb, wh])
        g = getattr(approx, kind)(-alpha, wb, wh, n)
        num, den = approx.fopi_rational(d.kp, d.ki, g)
        assert np.allclose(a["num"], num, rtol=1e-12) and np.allclose(a["den"], den, rtol=1e-12)
        assert math.isclose(a["dc_gain"], num[-1] / den[-1], rel_tol=1e-12)
        assert math.isclose(
            a["steady_state_error_pct"], 100.0 / (1.0 + K * a["dc_gain"]), rel_tol=1e-12
        )
        # the approximant's own error against (jw)^-alpha over its band, computed here
        grid = np.geomspace(wb, wh, 400)
        ratio = g.response(grid) / (1j * grid) ** (-alpha)
        e = a["s_alpha_error"]
        assert set(e) == {"max_mag_db", "max_phase_deg"}
        assert math.isclose(e["max_mag_db"], np.max(np.abs(20 * np.log10(np.abs(ratio)))))
        assert math.isclose(e["max_phase_deg"], np.max(np.abs(np.degrees(np.angle(ratio)))))
    with pytest.raises(DesignError, match="approximation must be 'crone1' or 'oustaloup', got 'x'"):
        design_fopi(K, TAU, w, k, alpha, approx_kind="x")


def test_kessler_and_cdm_keys_and_values() -> None:
    d = kessler_pi(K, TAU)
    assert set(d) == {"ti", "kp", "ki", "phase_margin_deg", "gain_crossover_rad_s"}
    assert d["kp"] == 0.0 and math.isclose(d["ki"], 1.0 / (2.0 * K * TAU), rel_tol=1e-12)
    good = {"jm": 0.0007, "jg": 0.0034, "jl": 0.0029, "ks": 198.49}
    for name in good:
        for bad in (0.0, -1.0, math.inf, math.nan):
            with pytest.raises(DesignError) as err:
                cdm_pid(**{**good, name: bad})
            assert str(err.value) == f"{name} must be > 0, got {bad}"


@pytest.mark.parametrize("gain", [0.0, -1.0, math.inf, math.nan])
def test_plant_gain_must_be_finite_and_positive(gain) -> None:
    with pytest.raises(DesignError) as err:
        design_fopi(gain, TAU, 3.0, 0.95, 0.95)
    assert str(err.value) == f"plant gain must be > 0, got {gain}"


def test_small_plant_gains_and_design_frequencies_are_fine() -> None:
    for gain, w in ((0.5, 3.0), (K, 0.5)):
        kp, ki = dulf_gains(gain, TAU, w, 0.99, 0.95)
        assert kp >= 0 and ki > 0


@pytest.mark.parametrize(
    "w,k,alpha,message",
    [
        (0.0, 0.95, 0.95, "design frequency must be > 0 rad/s, got 0.0"),
        (math.inf, 0.95, 0.95, "design frequency must be > 0 rad/s, got inf"),
        (-1.0, 0.95, 0.95, "design frequency must be > 0 rad/s, got -1.0"),
        (3.0, 0.0, 0.95, "k must satisfy 0 < k < 1"),
        (3.0, 1.0, 0.95, "k must satisfy 0 < k < 1"),
        (3.0, 0.95, 2.0, "alpha = 2.0 cannot reach"),
        (3.0, 0.95, 2.5, "alpha = 2.5 cannot reach"),
    ],
)
def test_infeasible_requests_are_refused_at_their_edges(w, k, alpha, message) -> None:
    with pytest.raises(DesignError) as err:
        dulf_gains(K, TAU, w, alpha, k)
    assert str(err.value).startswith(message)


def test_margins_of_a_delayed_integrator_closed_form() -> None:
    # L = w0/(jw) e^(-jwT): |L| = 1 at w0, phase -90 deg - w0 T (rad): PM = 90 - w0 T deg,
    # beyond -180 deg when w0 T > pi/2, so the phase must be continued, not wrapped
    for w0, delay in ((0.01, 0.0), (2.0, 0.3), (1.0, 4.0), (50.0, 0.1)):
        m = loop_margins(lambda w, w0=w0, t=delay: w0 / (1j * w) * np.exp(-1j * w * t))
        assert math.isclose(m.gain_crossover_rad_s, w0, rel_tol=1e-9)
        assert math.isclose(m.phase_margin_deg, 90.0 - math.degrees(w0 * delay), abs_tol=1e-6)
    none = loop_margins(lambda w: np.full(np.shape(w), 0.5 + 0j))  # |L| < 1 everywhere
    assert math.isnan(none.gain_crossover_rad_s) and math.isnan(none.phase_margin_deg)


# ---- hil/control/approx.py and fractional.py: the streaming operators and their checks ----


def _gl_reference(a: float, x: np.ndarray, period: float, memory: int | None) -> np.ndarray:
    """y_n = T^-a sum_{j <= min(n, L)} (-1)^j binom(a, j) x_{n-j}, the GL sum written out."""
    from scipy.special import binom

    n = x.size
    j = np.arange(n)
    c = (-1.0) ** j * binom(a, j) * period ** (-a)
    if memory is not None:
        c[memory + 1 :] = 0.0
    return np.array([np.dot(c[: i + 1], x[i::-1]) for i in range(n)])


@pytest.mark.parametrize("memory,n", [(50, 300), (8192 + 100, 200), (None, 9000)])
def test_gl_operator_is_the_gl_sum_written_out(memory, n) -> None:
    from hil.control.fractional import GLOperator

    rng = np.random.default_rng(7)
    x = rng.standard_normal(n)
    a, period = 0.6, 1e-3
    op = GLOperator(a, period, memory)
    got = np.array([op.step(v) for v in x])
    want = _gl_reference(a, x, period, memory)
    scale = np.max(np.abs(want))
    assert np.max(np.abs(got - want)) <= 1e-9 * scale
    op.reset()  # back to rest: the same outputs again
    again = np.array([op.step(v) for v in x[:300]])
    assert np.max(np.abs(again - want[:300])) <= 1e-9 * scale
    assert approx.impulse_response(op, 6).tolist() == pytest.approx(
        _gl_reference(a, np.eye(1, 6)[0], period, memory).tolist(), rel=1e-12
    )


def test_gl_operator_defaults_and_grid_checks() -> None:
    from hil.control.fractional import GLOperator

    assert GLOperator(0.5, 1e-3).memory == 100
    for memory in (0, -1):
        with pytest.raises(ValueError, match=f"memory must be >= 1 sample or None, got {memory}"):
            GLOperator(0.5, 1e-3, memory)


@pytest.mark.parametrize(
    "kw,message",
    [
        ({"a": -1.0}, None),
        ({"a": 1.0}, None),
        ({"a": 1.5}, None),
        ({"wb": 0.0}, None),
        ({"wb": 10.0, "wh": 10.0}, None),
        ({"n": 0}, "order"),
    ],
)
@pytest.mark.parametrize("kind", ["crone1", "oustaloup"])
def test_approximants_refuse_bad_orders_and_bands(kind, kw, message) -> None:
    args = {"a": -0.5, "wb": 0.3, "wh": 30.0, "n": 2} | kw
    with pytest.raises(ValueError) as err:
        getattr(approx, kind)(**args)
    if message:
        assert str(err.value).endswith("must be >= 1, got 0")
    assert getattr(approx, kind)(-0.5, 0.3, 30.0, 1).response(np.array([1.0])).size == 1


def test_discretise_defaults_and_checks() -> None:
    g = approx.crone1(-0.5, 0.3, 30.0, 2)
    T = 1e-3
    assert np.array_equal(approx.discretise(g, T), approx.discretise(g, T, "tustin"))
    for period in (0.0, -T):
        with pytest.raises(ValueError, match=f"period must be > 0, got {period}"):
            approx.discretise(g, period)
    for w in (-1.0, math.pi / T, 2 * math.pi / T):  # 0 means no prewarp
        with pytest.raises(ValueError, match=r"prewarp frequency must be in \(0, pi/T\)"):
            approx.discretise(g, T, "tustin", prewarp=w)
    with pytest.raises(ValueError, match="discretisation must be 'tustin' or 'zoh', got 'x'"):
        approx.discretise(g, T, "x")


def _sos_direct(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Each section's difference equation a0 y_n = b0 x_n + b1 x_n-1 + ... - a2 y_n-2."""
    for b0, b1, b2, a0, a1, a2 in sos:
        y = np.zeros_like(x)
        for n in range(x.size):
            acc = b0 * x[n]
            if n >= 1:
                acc += b1 * x[n - 1] - a1 * y[n - 1]
            if n >= 2:
                acc += b2 * x[n - 2] - a2 * y[n - 2]
            y[n] = acc / a0
        x = y
    return x


def test_sos_filter_runs_unnormalised_sections_and_resets() -> None:
    sos = np.array([[0.5, 0.2, 0.1, 2.0, -0.6, 0.1], [1.0, -0.3, 0.05, 1.5, 0.2, 0.05]])
    rng = np.random.default_rng(3)
    x = rng.standard_normal(60)
    f = approx.SosFilter(sos)
    got = np.array([f.step(v) for v in x])
    assert np.allclose(got, _sos_direct(sos, x), rtol=1e-12, atol=1e-15)
    f.reset()
    assert np.allclose([f.step(v) for v in x], got, rtol=0, atol=0)
    dc = np.prod([(s[0] + s[1] + s[2]) / (s[3] + s[4] + s[5]) for s in sos])
    assert math.isclose(f.primed_gain, dc, rel_tol=1e-12)
    f.prime(2.0)  # the steady state of a constant 2: the output stays 2 * DC gain
    assert [f.step(2.0) for _ in range(5)] == pytest.approx([2.0 * dc] * 5, rel=1e-12)
    integrator = approx.SosFilter([[1.0, 1.0, 0.0, 1.0, -1.0, 0.0]])  # a pole at z = 1
    assert integrator.primed_gain == math.inf


def test_responses_and_error_fields_computed_here() -> None:
    T = 1e-3
    sos = np.array([[0.5, 0.2, 0.1, 1.0, -0.6, 0.1]])
    w = np.array([1.0, 100.0, 1000.0])
    z = np.exp(1j * w * T)
    direct = (0.5 + 0.2 / z + 0.1 / z**2) / (1.0 - 0.6 / z + 0.1 / z**2)
    assert np.allclose(approx.sos_response(sos, w, T), direct, rtol=1e-12)
    h = np.array([1.0, -0.5, 0.25])
    assert np.allclose(approx.fir_response(h, w, T), 1.0 - 0.5 / z + 0.25 / z**2, rtol=1e-12)
    grid = approx.band_grid(0.3, 30.0)
    assert grid.size == 400 and grid[0] == 0.3 and math.isclose(grid[-1], 30.0)
    e = approx.approximation_error(-0.5, (1j * grid) ** -0.5 * 1.1, grid, 2.5)
    assert e.band_rad_s == (0.3, grid[-1]) and e.dc_gain == 2.5
    assert math.isclose(e.max_mag_db, 20 * math.log10(1.1)) and e.max_phase_deg < 1e-9
    line = approx.ApproxError((0.3, 30.0), 1.0, 2.0, 3.0).line()
    assert line == (
        "over [0.3, 30] rad/s: max |magnitude error| 1.000 dB, "
        "max |phase error| 2.000 deg; DC gain 3"
    )


# ---- hil/control/fopi.py: the realisations' defaults and the comparison table ----


def test_fopi_operators_take_their_documented_defaults_and_options() -> None:
    from hil.control.fopi import make_fopi, make_operator

    T = 1e-3
    assert make_operator(0.5, T, "gl").memory == 10000
    assert make_operator(-0.5, T, "constant_cost").memory == 10000
    g = approx.crone1(-0.5, 0.3, 30.0, 2)  # default band (0.3, 30) rad/s, order 2, Tustin
    assert np.array_equal(make_operator(-0.5, T, "crone1").sos, approx.discretise(g, T, "tustin"))
    warped = make_operator(-0.5, T, "crone1", prewarp=5.0).sos
    assert np.array_equal(warped, approx.discretise(g, T, "tustin", 5.0))
    with pytest.raises(ValueError, match=r"realisation must be one of .*, got 'x'"):
        make_operator(-0.5, T, "x")
    opts = {"approx_order": 3, "band": (0.5, 20.0), "discretisation": "tustin", "prewarp": 4.0}
    g3 = approx.oustaloup(1.0 - 0.9, 0.5, 20.0, 3)
    law = make_fopi(0.1, 2.0, 0.9, T, realisation="oustaloup", **opts)
    assert np.array_equal(law.pre.sos, approx.discretise(g3, T, "tustin", 4.0))
    zoh = make_fopi(0.1, 2.0, 0.9, T, realisation="oustaloup", **(opts | {"discretisation": "zoh"}))
    assert np.array_equal(zoh.pre.sos, approx.discretise(g3, T, "zoh"))
    assert make_fopi(0.1, 2.0, 0.9, T, realisation="gl", memory=77).pre.memory == 77


def test_compare_realisations_rows_recomputed_here() -> None:
    from hil.control.fopi import compare_realisations
    from hil.control.fractional import ConstantCostOperator, GLOperator

    a, T, L = -0.5, 1e-3, 60
    rows = compare_realisations(a, T, memory=L, prewarp=5.0)
    names = [n for n, _ in rows]
    assert names == [
        "crone1 n=2 continuous",
        "crone1 n=2 tustin",
        "crone1 n=2 zoh",
        "oustaloup n=2 continuous",
        "oustaloup n=2 tustin",
        "oustaloup n=2 zoh",
        f"gl L/T={L}",
        f"constant_cost L/T={L}",
    ]
    w = approx.band_grid(0.3, 30.0, 200)
    got = dict(rows)
    for kind in ("crone1", "oustaloup"):
        g = getattr(approx, kind)(a, 0.3, 30.0, 2)
        want = {
            "continuous": approx.approximation_error(a, g.response(w), w, g.dc_gain),
            "tustin": approx.approximation_error(
                a, approx.sos_response(approx.discretise(g, T, "tustin", 5.0), w, T), w, 0.0
            ),
            "zoh": approx.approximation_error(
                a, approx.sos_response(approx.discretise(g, T, "zoh"), w, T), w, 0.0
            ),
        }
        for method, e in want.items():
            row = got[f"{kind} n=2 {method}"]
            assert row.band_rad_s == e.band_rad_s
            assert math.isclose(row.max_mag_db, e.max_mag_db, rel_tol=1e-12)
            assert math.isclose(row.max_phase_deg, e.max_phase_deg, rel_tol=1e-12)
    for name, op in ((f"gl L/T={L}", GLOperator(a, T, L)), (f"constant_cost L/T={L}", None)):
        op = op or ConstantCostOperator(a, T, L)
        h = np.array([op.step(1.0)] + [op.step(0.0) for _ in range(L)])  # L + 1 samples
        e = approx.approximation_error(a, approx.fir_response(h, w, T), w, op.primed_gain)
        assert math.isclose(got[name].max_mag_db, e.max_mag_db, rel_tol=1e-12), name
        assert math.isclose(got[name].dc_gain, op.primed_gain, rel_tol=1e-12)
    assert len(compare_realisations(a, T, memory=L)) == 8  # order 2 by default: names above
    with pytest.raises(ValueError, match=r"band must end below the Nyquist frequency pi/T = 3142"):
        compare_realisations(a, T, band=(0.3, math.pi / T), memory=L)


# ---- hil/control/base.py: Controller.step's rate limit, saturation direction, bad input ----


def test_rate_limit_both_ways_and_saturation_flags() -> None:
    from hil.control.base import Controller
    from hil.control.integer import make_pi
    from hil.control.limits import Limits

    T, rate = 1e-3, 100.0  # 0.1 per step
    c = Controller(make_pi(10.0, 0.0, T), Limits(5.0, -5.0, rate_per_s=rate), T)
    want = 0.0
    for r in [1.0] * 30 + [-1.0] * 80:  # u_unlimited = 10 r: clamped to +-5, then rate-limited
        out = c.step(r, 0.0)
        want = max(min(10.0 * r, 5.0), -5.0)
        assert out.saturated is True and out.fault is False
    # up 30 x 0.1 = 3.0, then down 80 x 0.1 from 3.0 to -5.0 (reached after 80 steps)
    assert math.isclose(c.command, 3.0 - 80 * 0.1, abs_tol=1e-9) and want == -5.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_drive_saturation_freezes_the_integral_in_the_commands_direction(sign) -> None:
    from hil.control.base import Controller
    from hil.control.integer import make_pi
    from hil.control.limits import Limits

    T, ki = 1e-3, 100.0
    c = Controller(make_pi(0.0, ki, T), Limits(10.0, -10.0, anti_windup="conditional"), T)
    c.step(sign, 0.0)  # the command is now sign x T ki: positive or negative
    i0 = c.law.integral
    assert math.isclose(i0, sign * T * ki)
    out = c.step(sign, 0.0, drive_saturated=True)  # pulls further the same way: frozen
    assert c.law.integral == i0 and out.saturated is True
    c.step(-sign, 0.0, drive_saturated=True)  # pulls back out of the limit: moves
    assert math.isclose(c.law.integral, 0.0, abs_tol=1e-15)
    c.reset()  # command 0: no direction, so the drive's bit freezes nothing
    out = c.step(sign, 0.0, drive_saturated=True)
    assert math.isclose(c.law.integral, sign * T * ki) and out.saturated is True


def test_either_input_not_finite_holds_the_command() -> None:
    from hil.control.base import Controller
    from hil.control.integer import make_pi
    from hil.control.limits import Limits

    T = 1e-3
    c = Controller(make_pi(0.5, 20.0, T), Limits.symmetric(10.0), T)
    u = c.step(1.0, 0.0).u
    for r, y in ((math.nan, 0.0), (1.0, math.inf), (math.nan, math.nan)):
        out = c.step(r, y)
        assert out.fault is True and out.u == u
    out = c.step(1.0, 0.0)
    assert out.fault is False and out.u != u


# ---- 2026-12-25: survivors of the full control run (design.py) ----


def test_designs_out_of_floating_point_range_are_refused_with_what_overflowed() -> None:
    """Each design's _check_finite: the design named, the values that are not finite, and
    "inputs out of range" (a DesignError, which `hil design` reports with status 2)."""
    cases = [
        (lambda: cdm_pid(1.0, 1.0, 1e308, 1e308), "CDM gains", "(kp = inf)"),
        (lambda: kessler_pi(1e-160, 1e-150), "Kessler PI", "(ki = inf)"),  # Ti = 2e-310 > 0
        # M = k/sqrt(1-k^2)/|P| overflows: Ki = -M sin(phi)/(...) = inf, Kp = M cos(phi) - Ki (...)
        # = inf - inf = nan
        (lambda: dulf_gains(1e-308, 0.06, 3.0, 0.99, 0.95), "FO-PI gains", "(kp = nan, ki = inf)"),
    ]
    with np.errstate(all="ignore"):
        for make, what, shown in cases:
            with pytest.raises(DesignError) as err:
                make()
            assert (
                str(err.value)
                == f"{what} not finite in floating point {shown}: inputs out of range"
            )


@pytest.mark.parametrize("kind", ["crone1", "oustaloup"])
def test_an_approximant_out_of_range_names_its_band_order_and_coefficients(kind) -> None:
    # w = 1e160 rad/s: the band [1e159, 1e161]; the denominator's constant term is the
    # product of the poles, ~1e320: beyond the largest double
    with np.errstate(all="ignore"), pytest.raises(DesignError) as err:
        design_fopi(1.0, 0.06025, 1e160, 0.99, 0.95, approx_kind=kind)
    text = str(err.value)
    head = (
        f"{kind} approximant over [1e+159, 1e+161] rad/s (order 2) not finite in floating point ("
    )
    assert text.startswith(head) and text.endswith("): inputs out of range")
    assert "num[1] = inf" in text and "den[2] = inf" in text
    # a band near zero: num and den underflow to 0 and their ratio, the DC gain, is 0/0
    with np.errstate(all="ignore"), pytest.raises(DesignError) as err:
        design_fopi(K, TAU, 3.0, 0.95, 0.95, approx_kind=kind, band=(1e-200, 1e-199))
    assert str(err.value) == (
        "the approximant's DC gain not finite in floating point (dc_gain = nan): "
        "inputs out of range"
    )


def test_kessler_ti_out_of_range_and_a_small_ti_closed_form() -> None:
    for gain, tau, ti in ((1e-200, 1e-200, "0.0"), (1e200, 1e200, "inf")):
        with np.errstate(all="ignore"), pytest.raises(DesignError) as err:
            kessler_pi(gain, tau)
        assert str(err.value) == (
            f"Ti = 2 K T = {ti} is out of floating-point range (K = {gain}, T = {tau})"
        )
    # Ti = 0.2 s < 1 is fine. L = 1/(2 T s (T s + 1)): |L| = 1 at x = (wT)^2 with
    # 4 x^2 + 4 x - 1 = 0, x = (sqrt 2 - 1)/2; phase margin 90 deg - atan(wT)
    d = kessler_pi(1.0, 0.1)
    wt = math.sqrt((math.sqrt(2.0) - 1.0) / 2.0)
    assert d["ti"] == 0.2 and math.isclose(d["ki"], 5.0)
    assert math.isclose(d["gain_crossover_rad_s"], wt / 0.1, rel_tol=1e-9)
    assert math.isclose(d["phase_margin_deg"], 90.0 - math.degrees(math.atan(wt)), rel_tol=1e-9)


def test_alpha_zero_is_refused_even_where_alpha_min_rounds_to_zero() -> None:
    # w T = 6e298: atan rounds to pi/2, so alpha_min = 0.0 and only alpha > 0 refuses 0
    with pytest.raises(DesignError) as err:
        dulf_gains(K, 0.06, 1e300, 0.0, 0.9)
    assert str(err.value).startswith("alpha = 0.0 cannot reach angle(C P) = -90 deg")


def test_margins_of_a_crossover_above_4000_rad_s_and_a_phase_beyond_two_turns() -> None:
    # L = w0/(j w) e^(-j w T): crossover w0, phase margin 90 deg - w0 T (closed form)
    m = loop_margins(lambda w: 1e5 / (1j * w))
    assert math.isclose(m.gain_crossover_rad_s, 1e5, rel_tol=1e-9)
    assert math.isclose(m.phase_margin_deg, 90.0, abs_tol=1e-9)
    m = loop_margins(lambda w: 1.0 / (1j * w) * np.exp(-1j * w * 10.0))  # -573 deg of delay
    assert math.isclose(m.gain_crossover_rad_s, 1.0, rel_tol=1e-9)
    assert math.isclose(m.phase_margin_deg, 90.0 - math.degrees(10.0), abs_tol=1e-6)


# ---- 2026-12-25: survivors of the full control run (approx.py, fopi.py) ----


def test_a_primed_filter_of_three_sections_keeps_each_sections_state() -> None:
    """prime() sets section i's two states; step() must read section i's (with three
    sections a wrong index order gives the second section the third's states)."""
    sos = np.array(
        [
            [0.5, 0.2, 0.1, 1.0, -0.6, 0.1],
            [1.0, -0.3, 0.05, 1.0, 0.2, 0.05],
            [0.3, 0.3, 0.0, 1.0, -0.9, 0.0],
        ]
    )
    dc = np.prod([(s[0] + s[1] + s[2]) / (s[3] + s[4] + s[5]) for s in sos])
    f = approx.SosFilter(sos)
    f.prime(2.0)
    assert [f.step(2.0) for _ in range(4)] == pytest.approx([2.0 * dc] * 4, rel=1e-12)


def test_fir_grid_is_the_band_grid_and_eight_points_per_ripple() -> None:
    from hil.control.fopi import fir_grid

    h, T, band = np.ones(50), 1e-3, (0.3, 400.0)
    step = 2 * math.pi / (50 * T) / 8  # a ripple period 2 pi / (N T), 8 points in each
    want = np.r_[np.geomspace(0.3, 400.0, 17), np.arange(0.3, 400.0, step)]
    assert np.array_equal(fir_grid(h, band, T, 17), want)


def _lorentz(w, w0: float, height: float, width: float):
    return height / (1.0 + ((np.asarray(w) - w0) / width) ** 2)


def test_peak_error_finds_peaks_between_the_grid_points() -> None:
    """A response whose error against (jw)^0 = 1 is known in closed form: magnitude error
    (dB) a broad bump of 1 dB plus a narrow spike of 3 dB at 1.2345 rad/s that no grid point
    sees; phase error a narrow spike of 7 deg at 1.789 rad/s. Refinement must find 3 dB and
    7 deg (the grid alone sees about 1 dB and 0 deg)."""
    from hil.control.fopi import peak_error

    def resp(w):
        db = _lorentz(w, 1.5, 1.0, 0.3) + _lorentz(w, 1.2345, 3.0, 0.002)
        deg = _lorentz(w, 1.789, 7.0, 0.002)
        return 10.0 ** (db / 20.0) * np.exp(1j * np.radians(deg))

    band, grid = (1.0, 2.0), np.geomspace(1.0, 2.0, 21)
    coarse = approx.approximation_error(0.0, resp(grid), grid, 1.0)
    assert coarse.max_mag_db < 1.5 and coarse.max_phase_deg < 1.0
    e = peak_error(0.0, resp, band, grid, 1.0)
    # the true maximum by brute force on a grid of 1e-7 rad/s around the spike (the bump
    # under it moves it slightly off 1.2345)
    fine = np.linspace(1.2345 - 0.01, 1.2345 + 0.01, 200_001)
    top = float(np.max(_lorentz(fine, 1.5, 1.0, 0.3) + _lorentz(fine, 1.2345, 3.0, 0.002)))
    assert e.max_mag_db == pytest.approx(top, abs=1e-7)
    assert e.max_phase_deg == pytest.approx(7.0, abs=1e-7)
    assert e.band_rad_s == band and e.dc_gain == 1.0


def test_margins_of_a_loop_above_one_only_in_a_narrow_band() -> None:
    """L = g wn^2 / (s^2 + 2 z wn s + wn^2), g = 0.05, z = 0.001: |L| > 1 only within
    about 2.5 % of wn = 10 rad/s (a grid of 50 points over 1e-4..1e6 steps by 60 %). With
    x = (w/wn)^2, |L| = 1 where x^2 - (2 - 4 z^2) x + 1 - g^2 = 0: the highest crossing is
    the larger root; the phase there is -atan2(2 z u, 1 - x), u = sqrt(x)."""
    g, z, wn = 0.05, 0.001, 10.0
    m = loop_margins(lambda w: g * wn**2 / ((1j * w) ** 2 + 2 * z * wn * 1j * w + wn**2))
    b = 2.0 - 4.0 * z * z
    x = b / 2 + math.sqrt(b * b / 4 - (1.0 - g * g))
    u = math.sqrt(x)
    assert math.isclose(m.gain_crossover_rad_s, wn * u, rel_tol=1e-9)
    pm = 180.0 - math.degrees(math.atan2(2 * z * u, 1.0 - x))
    assert math.isclose(m.phase_margin_deg, pm, abs_tol=1e-6)


@pytest.mark.parametrize(
    "zeros,poles",
    [
        ([-1.0], [-2.0, -3.0]),  # not biproper
        ([-1.0 + 1.0j, -1.0 - 1.0j], [-2.0, -3.0]),  # complex zeros only
        ([-1.0, -4.0], [-2.0 + 1.0j, -2.0 - 1.0j]),  # complex poles only
    ],
)
def test_zoh_refuses_what_it_cannot_discretise_each_case_alone(zeros, poles) -> None:
    g = approx.Zpk(np.array(zeros), np.array(poles), 1.0)
    with pytest.raises(ValueError) as err:
        approx.discretise(g, 1e-3, "zoh")
    assert str(err.value) == "ZOH here handles biproper approximants with real zeros and poles"
