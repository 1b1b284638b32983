"""Every refusal in hil/control names the value it got and what is allowed (the house rule).

Survivors of `make mutation` that replaced an error text with None or "XX...XX": a refusal
without its value is not a clear error. Each test below calls the refusing function inside
the test (mutmut attributes only calls made while a test runs) and matches the whole
message, written here from the rule (key, value, allowed), not copied from a run.
"""

from __future__ import annotations

import re

import pytest

from hil.control import approx, fopi, fractional, integer, pidk
from hil.control.base import Controller
from hil.control.integer import make_pi
from hil.control.limits import Limits


def _refused(fn, *args, text: str, exc=ValueError, **kw) -> None:
    with pytest.raises(exc, match="^" + re.escape(text) + "$"):
        fn(*args, **kw)


def test_pid_setpoint_weighting_refusal_names_both_choices_and_the_value() -> None:
    _refused(
        integer.make_pid,
        1.0,
        1.0,
        0.1,
        0.001,
        setpoint_weighting="both",
        text="setpoint_weighting must be 'set_point_i' or 'error', got 'both'",
    )


def test_pidk_realisation_refusal_lists_the_realisations() -> None:
    _refused(
        pidk.make_pidk,
        1.0,
        1.0,
        0.1,
        0.5,
        0.001,
        realisation="crone1",
        text="realisation must be one of ('short_memory_gl', 'constant_cost'), got 'crone1'",
    )


def test_fopi_realisation_refusal_lists_the_realisations() -> None:
    _refused(
        fopi.make_operator,
        -0.5,
        0.001,
        "tustin",
        text="realisation must be one of ('crone1', 'oustaloup', 'gl', 'constant_cost'), "
        "got 'tustin'",
    )


def test_gl_coefficients_refuse_a_negative_count() -> None:
    _refused(fractional.gl_coefficients, 0.5, -1, text="n must be >= 0, got -1")


@pytest.mark.parametrize("period", [0.0, -0.001, float("inf")])
def test_operators_refuse_a_period_that_is_not_positive_and_finite(period) -> None:
    _refused(fractional.GLOperator, 0.5, period, 10, text=f"period must be > 0, got {period}")


def test_operators_refuse_an_empty_memory() -> None:
    _refused(fractional.GLOperator, 0.5, 0.001, 0, text="memory must be >= 1 sample or None, got 0")


def test_controller_refuses_a_period_that_is_not_positive() -> None:
    law = make_pi(1.0, 1.0, 0.001)
    _refused(
        Controller, law, Limits(upper=1.0, lower=-1.0), 0.0, text="period must be > 0, got 0.0"
    )


@pytest.mark.parametrize(
    ("kw", "text"),
    [
        (dict(upper=float("nan"), lower=0.0), "limits must be finite"),
        (dict(upper=1.0, lower=1.0), "lower (1.0) must be < upper (1.0)"),
        (dict(upper=1.0, lower=0.0, rate_per_s=0.0), "rate_per_s must be > 0 or None, got 0.0"),
        (
            dict(upper=1.0, lower=0.0, tracking_gain=-1.0),
            "tracking_gain must be >= 0 or None, got -1.0",
        ),
    ],
)
def test_limits_refusals_name_the_value(kw, text) -> None:
    _refused(Limits, text=text, **kw)


def test_approximants_refuse_a_band_order_or_exponent_out_of_range() -> None:
    _refused(
        approx.oustaloup, 0.5, 2.0, 1.0, 2, text="band must satisfy 0 < wb < wh, got [2.0, 1.0]"
    )
    _refused(approx.oustaloup, 0.5, 0.1, 10.0, 0, text="Oustaloup order N must be >= 1, got 0")
    _refused(approx.crone1, 0.5, 0.1, 10.0, 0, text="CRONE order n must be >= 1, got 0")
    _refused(
        approx.crone1,
        1.5,
        0.1,
        10.0,
        2,
        text="a rational approximation of s^a here needs -1 < a < 1, got a = 1.5 "
        "(for a fractional integral of order > 1 use the split form)",
    )


def test_discretise_refuses_period_method_and_prewarp_out_of_range() -> None:
    g = approx.oustaloup(-0.5, 0.3, 30.0, 2)
    _refused(approx.discretise, g, 0.0, "tustin", text="period must be > 0, got 0.0")
    _refused(
        approx.discretise,
        g,
        0.001,
        "euler",
        text="discretisation must be 'tustin' or 'zoh', got 'euler'",
    )
    _refused(
        approx.discretise,
        g,
        0.001,
        "tustin",
        4000.0,
        text="prewarp frequency must be in (0, pi/T) = (0, 3142) rad/s",
    )


def test_compare_realisations_refuses_a_band_beyond_nyquist() -> None:
    _refused(
        fopi.compare_realisations,
        -0.5,
        0.01,
        band=(0.3, 400.0),
        text="band must end below the Nyquist frequency pi/T = 314.2 rad/s",
    )


def test_compare_realisations_defaults_are_a_10000_sample_memory_and_200_frequencies() -> None:
    # the signature's defaults (what `compare_realisations(a, T)` promises): the GL rows are
    # named by their memory, and the band grid has 200 points
    rows = fopi.compare_realisations(-0.5, 1e-3)
    names = [name for name, _ in rows]
    assert "gl L/T=10000" in names and "constant_cost L/T=10000" in names
    assert rows == fopi.compare_realisations(-0.5, 1e-3, memory=10000, n_freq=200)
    assert rows != fopi.compare_realisations(-0.5, 1e-3, memory=10000, n_freq=201)
