"""Design tools against the papers' numbers (corrected per docs/papers.md) and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.control.design import (
    DesignError,
    cdm_pid,
    design_fopi,
    dulf_alpha_min,
    dulf_gains,
    first_order_plant,
    fopi_response,
    kessler_pi,
)

K, TAU = 194.0, 0.06025


def test_dulf_gains_from_the_vector_form() -> None:
    """docs/papers.md, "The FO-PI gains: the sign typos": the vector form gives
    Kp = 0.0016004, Ki = 0.044671 (paper: 0.0016, 0.0447) at w = 3, alpha = 0.95, k = 0.95."""
    kp, ki = dulf_gains(K, TAU, 3.0, 0.95, 0.95)
    # by hand: C(jw) P(jw) = M e^(-j pi/2), M = k/sqrt(1 - k^2), so C(jw) = -j M / P(jw);
    # with C(jw) = Kp + Ki w^-a (cos(a pi/2) - j sin(a pi/2)), the imaginary part gives Ki
    # and the real part Kp
    w, a, k = 3.0, 0.95, 0.95
    c = -1j * (k / math.sqrt(1 - k * k)) * (1j * w * TAU + 1) / K
    ki_hand = -c.imag * w**a / math.sin(a * math.pi / 2)
    kp_hand = c.real - ki_hand * w**-a * math.cos(a * math.pi / 2)
    assert math.isclose(kp, kp_hand, rel_tol=1e-12) and math.isclose(ki, ki_hand, rel_tol=1e-12)
    # the paper's printed 0.0016 and 0.0447, to their digits
    assert round(kp, 4) == 0.0016 and round(ki, 4) == 0.0447
    # and the two conditions hold at w (checked on C(jw) P(jw) directly)
    w = np.array([3.0])
    cp = fopi_response(kp, ki, 0.95)(w)[0] * first_order_plant(K, TAU)(w)[0]
    assert math.isclose(abs(cp), 0.95 / math.sqrt(1 - 0.95**2), rel_tol=1e-12)
    assert math.isclose(math.degrees(np.angle(cp)), -90.0, abs_tol=1e-9)


def test_paper_printed_ki_formula_is_not_what_gives_its_own_numbers() -> None:
    # the printed step 3: Ki = k_l (1/|P|) cos(angle P) / (w^-alpha sin(alpha pi/2)),
    # k_l = sqrt(k^2/(1-k^2))/|P|: |P| twice, a wrong sign/trig; far from the paper's 0.0447
    w, a, k = 3.0, 0.95, 0.95
    p = complex(first_order_plant(K, TAU)(np.array([w]))[0])
    kl = math.sqrt(k * k / (1 - k * k)) / abs(p)
    printed = kl / abs(p) * math.cos(np.angle(p)) / (w**-a * math.sin(a * math.pi / 2))
    assert abs(printed - 0.0447) > 0.5 * 0.0447
    assert abs(dulf_gains(K, TAU, w, a, k)[1] - 0.0447) < 0.0001


def test_kessler_ti_and_its_phase_margin() -> None:
    d = kessler_pi(K, TAU)
    assert math.isclose(d["ti"], 2 * K * TAU, rel_tol=1e-12)  # docs/papers.md: Ti = 2 k T
    assert round(d["ti"], 3) == 23.377  # the value docs/papers.md and the README print
    # L = 1/(2 T s (T s + 1)): |L| = 1 at x = wT with x^2 (1 + x^2) = 1/4, x^2 = (sqrt2 - 1)/2;
    # PM = 90 - atan(x) deg = 65.53 deg (the paper's "65 deg")
    x = math.sqrt((math.sqrt(2) - 1) / 2)
    assert math.isclose(d["gain_crossover_rad_s"], x / TAU, rel_tol=1e-9)
    assert math.isclose(d["phase_margin_deg"], 90 - math.degrees(math.atan(x)), abs_tol=1e-7)


def test_cdm_gains_corrected() -> None:
    """docs/papers.md: eq. (14) on the two-inertia model J_M = Jm + Jg gives Kd = -0.00278
    (paper -0.003), Ki = 72.178, Kp = 0.9754 (paper 0.979)."""
    jm, jg, jl, ks = 0.0007, 0.0034, 0.0029, 198.49  # Table 1
    d = cdm_pid(jm, jg, jl, ks)
    # corrected eq. (14), typed here from docs/papers.md
    assert math.isclose(d["kp"], 10 * math.sqrt(2) / 11 * math.sqrt(jl * ks), rel_tol=1e-12)
    assert math.isclose(d["ki"], 4 / 11 * ks, rel_tol=1e-12)
    assert math.isclose(d["kd"], 5 / 11 * jl - (jm + jg), rel_tol=1e-12)
    # and the rounded values the docs print
    assert (round(d["kp"], 4), round(d["ki"], 3), round(d["kd"], 5)) == (0.9754, 72.178, -0.00278)
    assert abs(d["kp"] - 0.979) > 1e-3  # the printed value does not follow from eq. (14)
    # Kd with J_M = Jm alone (the printed "- J_m") would be -0.00018, not the paper's -0.003
    assert abs((5 / 11 * 0.0029 - 0.0007) - -0.00278) > 0.002


def test_fopi_true_crossover_differs_from_the_design_frequency() -> None:
    d = design_fopi(K, TAU, 3.0, 0.95, 0.95, approx_kind="crone1", order=2)
    wc = d.margins.gain_crossover_rad_s
    loop = lambda w: fopi_response(d.kp, d.ki, 0.95)(w) * first_order_plant(K, TAU)(w)  # noqa: E731
    assert math.isclose(abs(loop(np.array([wc]))[0]), 1.0, rel_tol=1e-9)
    pm = 180 + math.degrees(np.angle(loop(np.array([wc]))[0]))
    assert math.isclose(d.margins.phase_margin_deg, pm, abs_tol=1e-9)
    assert wc > 3 * 2  # |CP(j3)| = 3.04 > 1: the loop crosses well above w = 3
    a = d.approx
    # the approximant's DC gain and the 3.4 % it leaves (docs/papers.md)
    assert math.isclose(a["dc_gain"], a["num"][-1] / a["den"][-1])
    assert 3.3 < a["steady_state_error_pct"] < 3.5
    # the paper reports 95 deg with its approximant; ours with the same approximant:
    assert 94.0 < a["phase_margin_deg"] < 97.0


def test_infeasible_requests_state_the_range() -> None:
    a_min = dulf_alpha_min(TAU, 3.0)
    assert math.isclose(a_min, 1 - 2 / math.pi * math.atan(3 * TAU))
    with pytest.raises(DesignError, match=r"feasible range 0\.886"):
        dulf_gains(K, TAU, 3.0, 0.8, 0.95)
    # at alpha_min exactly, Kp = 0: the pure fractional integral meets the phase condition
    kp, _ = dulf_gains(K, TAU, 3.0, a_min, 0.95)
    assert abs(kp) < 1e-12
    with pytest.raises(DesignError, match="0 < k < 1"):
        dulf_gains(K, TAU, 3.0, 0.95, 1.0)
    with pytest.raises(DesignError, match="time constant must be > 0"):
        kessler_pi(K, 0.0)
    with pytest.raises(DesignError, match="jl must be > 0"):
        cdm_pid(0.0007, 0.0034, -1.0, 198.49)
