"""Step metrics on analytic first- and second-order responses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from hil.metrics import step_metrics

TAU = 0.1
DT = 1e-4


def first_order(t: np.ndarray) -> np.ndarray:
    return 1.0 - np.exp(-t / TAU)


def test_first_order_closed_forms() -> None:
    t = np.arange(0, 20 * TAU, DT)
    m = step_metrics(t, first_order(t), 1.0)
    # sampling at DT = TAU/1000 and linear interpolation: errors ~ DT
    # y_final is the mean of the last 5 %, a hair below the last sample: overshoot ~1e-7 %
    assert m.overshoot_pct < 1e-5
    assert math.isclose(m.rise_time_s, TAU * math.log(9), abs_tol=2 * DT)
    assert math.isclose(m.settling_time_s["2%"], TAU * math.log(50), abs_tol=2 * DT)
    assert math.isclose(m.settling_time_s["5%"], TAU * math.log(20), abs_tol=2 * DT)
    assert abs(m.steady_state_error) < 1e-7  # e^-19 at the end
    # IAE = int e^(-t/tau) = tau; ITAE = int t e^(-t/tau) = tau^2 (trapezoid: O(DT^2))
    assert math.isclose(m.iae, TAU, rel_tol=1e-5)
    assert math.isclose(m.itae, TAU**2, rel_tol=1e-5)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot_rise_and_settling(zeta: float) -> None:
    wn = 10.0
    wd = wn * math.sqrt(1 - zeta**2)

    def y(t):
        return 1 - np.exp(-zeta * wn * t) * (
            np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)
        )

    t = np.arange(0, 30 / (zeta * wn), DT)
    m = step_metrics(t, y(t), 1.0)
    assert math.isclose(
        m.overshoot_pct, 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), abs_tol=1e-3
    )
    t10 = brentq(lambda s: y(s) - 0.1, 0, math.pi / wd)
    t90 = brentq(lambda s: y(s) - 0.9, 0, math.pi / wd)
    assert math.isclose(m.rise_time_s, t90 - t10, abs_tol=2 * DT)
    for key, band in (("2%", 0.02), ("5%", 0.05)):
        # the envelope e^(-zeta wn t)/sqrt(1-zeta^2) bounds |y - 1|: settled before it
        # reaches the band, and within half a period of it
        bound = math.log(1 / (band * math.sqrt(1 - zeta**2))) / (zeta * wn)
        assert bound - math.pi / wd - DT <= m.settling_time_s[key] <= bound + DT


def test_downward_step_steady_state_error_and_saturation_share() -> None:
    t = np.arange(0, 20 * TAU, DT)
    y = 100 - 50 * first_order(t) * 0.966  # settles at 51.7 for a setpoint of 50
    sat = t < 0.05
    m = step_metrics(t, y, 50.0, saturated=sat)
    assert math.isclose(m.final, 100 - 50 * 0.966, rel_tol=1e-6)
    assert math.isclose(m.steady_state_error, 50 - (100 - 48.3), rel_tol=1e-5)
    assert math.isclose(m.steady_state_error_pct, -3.4, rel_tol=1e-4)
    assert m.overshoot_pct < 1e-5 and m.overshoot_setpoint_pct == 0.0
    assert math.isclose(m.rise_time_s, TAU * math.log(9), abs_tol=2 * DT)
    assert math.isclose(m.saturation_share, sat.mean())


def test_step_time_and_unsettled_record() -> None:
    t = np.arange(0, 3.0, DT)  # 25 tau after the step: settled
    y = np.where(t < 0.5, 0.0, first_order(np.clip(t - 0.5, 0, None)))
    m = step_metrics(t, y, 1.0, t0=0.5)
    assert math.isclose(m.rise_time_s, TAU * math.log(9), abs_tol=2 * DT)
    assert math.isclose(m.settling_time_s["2%"], TAU * math.log(50), abs_tol=2 * DT)
    # a response that never settles: the last sample is outside the band
    t1 = np.arange(0, 1.0, DT)
    osc = np.where(t1 < 0.1, 0.0, 1 + 0.5 * np.cos(50 * t1))
    assert step_metrics(t1, osc, 1.0).settling_time_s["2%"] is None
