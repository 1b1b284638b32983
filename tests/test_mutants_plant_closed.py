"""Tests for the mutants of plant_emulator/ that the 2026-12-25 full run let survive
(`make mutation GROUPS=plant`, docs/testing.md "Survivors").

Expected values are closed forms or independent computations written here: a polynomial's
sign just after 0 read off its coefficients, the Taylor order of a scalar exponential, the
probe's row sums in exact rationals (the values its docstring states), a rigid motor's step
and its Coulomb coast-down solved by hand, a first-order transfer function, the encoder's
noise drawn from its own seeded ``random.Random``. Each test builds its own objects
(mutmut attributes only what runs inside a test).
"""

from __future__ import annotations

import math
import random
from fractions import Fraction

import numpy as np
import pytest

from drivers.encoder import EncoderParams
from plant_emulator import fixed_order as fo
from plant_emulator.integrate import (
    PiecewiseAffineFlow,
    Region,
    _first_negative,
    _leading_sign,
    _value_slope,
    taylor_order,
)
from plant_emulator.models import (
    Chain,
    Coupling,
    Plant,
    chain_from_params,
    linear_matrices,
    linear_model,
    make_plant,
)
from plant_emulator.params import (
    DcMotorParams,
    DriveParams,
    ModularServoParams,
    RigConfig,
    ThreeInertiaParams,
)

# -- _leading_sign: which coefficient matters is relative to the largest |c_j| h^j --------


def test_leading_sign_of_nothing_is_entering() -> None:
    """No coefficients: +1 exactly (a sign, the caller compares it with 0)."""
    assert _leading_sign([], 1.0) == 1.0


@pytest.mark.parametrize(
    "c,h,want",
    [
        # everything small: the threshold is relative (1e-13 of 1e-14), so c0 matters
        ([-1e-14, 1e-20], 1.0, -1.0),
        # c0 = 1e-12 against |c1| h = 1e-3: 1e-9 of the largest term, it matters
        ([1e-12, -1.0], 1e-3, 1.0),
        # c1 weighs c1 h = 1e-23 against c2 h^2 = 1e-6: below 1e-13 of it, the curvature decides
        ([0.0, 1e-20, -1.0], 1e-3, -1.0),
        # a large scale: c0 = 1e-12 is below 1e-13 of 1e3, so the slope decides
        ([1e-12, -1e3], 1.0, -1.0),
    ],
)
def test_leading_sign_weighs_each_term_by_h_power_against_the_largest(c, h, want) -> None:
    # the rule written out: the first |c_j| h^j above 1e-13 of max_j |c_j| h^j gives the sign
    terms = [abs(a) * h**j for j, a in enumerate(c)]
    first = next(j for j, t in enumerate(terms) if t > 1e-13 * max(terms))
    assert math.copysign(1.0, c[first]) == want  # the case is what its comment says
    assert _leading_sign(c, h) == want


# -- taylor_order: the defaults (tol 1e-17, at most 40 terms) -----------------------------


def _needed(x: float, tol: float = 1e-17) -> int:
    """First j with x^j / j! <= tol e^x: the order for expm of the 1x1 matrix [x] at h = 1."""
    return next(j for j in range(1, 200) if abs(x) ** j / math.factorial(j) <= tol * math.exp(x))


def test_taylor_order_default_tolerance_is_1e_17() -> None:
    for x in (0.5, 3.0, -2.0):
        assert taylor_order(np.array([[x]]), 1.0) == _needed(x)


def test_taylor_order_stops_at_40_terms_by_default_and_honours_max_order() -> None:
    x = next(v for v in np.arange(5.0, 9.0, 0.05) if _needed(float(v)) == 41)
    m = np.array([[float(x)]])
    with pytest.raises(ValueError, match="did not converge"):
        taylor_order(m, 1.0)  # 41 terms needed, 40 allowed
    assert taylor_order(m, 1.0, max_order=41) == 41
    with pytest.raises(ValueError, match="did not converge"):
        taylor_order(np.array([[1.0]]), 1.0, max_order=_needed(1.0) - 1)


# -- fixed_order: the reference sum and the import-time probe -----------------------------


def test_sequential_refuses_rows_and_vectors_of_different_lengths() -> None:
    with pytest.raises(ValueError):
        fo.sequential([[1.0, 2.0]], [1.0])
    with pytest.raises(ValueError):
        fo.sequential([[1.0]], [1.0, 2.0])


def test_the_probe_is_the_one_its_docstring_states() -> None:
    """Row 0: 1 + fourteen 2^-53 (in order: 1); row 1: -1 + (1 + 2^-27)(1 - 2^-27) = -2^-54
    exactly (rounded product then sum: 0). The exact sums in rationals, the in-order ones by
    the reference: what makes the probe tell another order or FMA apart."""
    a, x = fo._probe()
    assert a.shape == (2, 16) and x.shape == (16,)
    exact = [sum(Fraction(u) * Fraction(v) for u, v in zip(row, x, strict=True)) for row in a]
    assert exact == [1 + Fraction(14, 2**53), Fraction(-1, 2**54)]
    assert fo.sequential(a.tolist(), x.tolist()) == [1.0, 0.0]


# -- models: units, descriptions, the linear model's input scale --------------------------


def test_modular_servo_in_volts_steps_to_gain_over_volts_per_unit() -> None:
    """Rigid servo, input in volts: J w' = ku u / V - b w, so w = k u / V (1 - e^-t/T)."""
    p = ModularServoParams(input_unit="volts", volts_per_unit=12.0)
    rig = RigConfig(model=p, drive=DriveParams(limit=24.0))
    plant = make_plant(rig, EncoderParams())
    u = 6.0
    for n in range(1, 201):
        plant.advance(1e-3, u)
        want = p.gain * u / 12.0 * (1.0 - math.exp(-n * 1e-3 / p.tau_s))
        assert plant.motor_speed_rad_s == pytest.approx(want, rel=1e-11)
    geared = chain_from_params(ModularServoParams(input_unit="volts", backlash=True))
    assert geared.input_scale == 1.0 / 12.0


def test_modular_servo_description_names_every_module() -> None:
    on = ModularServoParams(backlash=True, damping_module=True, inertia_load=True)
    assert chain_from_params(on).description == (
        "modular servo: motor -(backlash)- load + damping + inertia"
    )
    rigid = ModularServoParams(damping_module=True, inertia_load=True)
    assert chain_from_params(rigid).description == "modular servo, rigid: motor + damping + inertia"


@pytest.mark.parametrize("lag", [0.0, 0.004])
def test_dc_motor_linear_model_in_volts_is_k_over_v_first_order(lag: float) -> None:
    """From the command (volts) to the speed: k / (V (T s + 1) (lag s + 1))."""
    p = DcMotorParams(input_unit="volts", volts_per_unit=12.0)
    a, b, c, d = linear_model(chain_from_params(p, DriveParams(lag_s=lag)))
    for w in (0.0, 3.0, 40.0, 900.0):
        s = 1j * w
        got = (c @ np.linalg.solve(s * np.eye(a.shape[0]) - a, b))[0, 0] + d[0, 0]
        want = p.gain / 12.0 / ((p.tau_s * s + 1.0) * (lag * s + 1.0))
        assert abs(got - want) <= 1e-12 * abs(want)


def test_a_chain_with_more_inertias_than_dampings_is_refused() -> None:
    bad = Chain(names=("motor", "load"), inertias=(1.0, 2.0), dampings=(0.1,))
    with pytest.raises(ValueError):
        linear_model(bad)
    with pytest.raises(ValueError):
        linear_matrices(bad)


# -- Plant: the region set_state picks, the coast-down of a slow start, encoder noise -----


@pytest.mark.parametrize("side", [1, -1])
def test_set_state_beyond_either_edge_is_in_contact_on_that_side(side: int) -> None:
    p = ThreeInertiaParams()
    delta = math.radians(p.backlash_deg)
    plant = make_plant(RigConfig(model=p), EncoderParams())
    plant.set_state(motor_angle_rad=side * (delta + 1e-4))  # deflection motor - gear
    assert plant.contact == side and plant.state()["backlash_contact"] == side
    plant.set_state(motor_angle_rad=side * 0.5 * delta)
    assert plant.contact == 0


def _coulomb_servo(fc: float):
    p = ModularServoParams(coulomb_nm=fc)
    return p, make_plant(RigConfig(model=p, drive=DriveParams(limit=1.0)), EncoderParams())


@pytest.mark.parametrize("w0", [0.5, -0.5])
def test_a_slow_start_slides_to_the_closed_form_stop(w0: float) -> None:
    """|w0| < 1 rad/s still slides: w(t) = (|w0| + fc/b) e^-t/T - fc/b, stop at
    t* = T ln(1 + b |w0| / fc), then stuck."""
    fc = 2e-5
    p, plant = _coulomb_servo(fc)
    b = p.motor_inertia_kg_m2 / p.tau_s
    plant.set_state(motor_speed_rad_s=w0)
    assert not plant.state()["motor_stuck"]
    t_stop = p.tau_s * math.log(1.0 + b * abs(w0) / fc)
    n = int(t_stop / 1e-4)
    for k in range(1, n + 1):
        plant.advance(1e-4, 0.0)
        w = (abs(w0) + fc / b) * math.exp(-k * 1e-4 / p.tau_s) - fc / b
        assert plant.motor_speed_rad_s == pytest.approx(math.copysign(w, w0), abs=1e-12)
    plant.advance(2e-3, 0.0)
    assert plant.motor_speed_rad_s == 0.0 and plant.state()["motor_stuck"]


@pytest.mark.parametrize("sigma", [0.5, 1.0])
def test_encoder_noise_is_the_seeded_gauss_added_before_the_floor(sigma: float) -> None:
    """count = floor(angle / rad_per_count + N(0, sigma)), N drawn from random.Random(seed)."""
    enc = EncoderParams(noise_counts=sigma)
    plant = make_plant(RigConfig(model=DcMotorParams()), enc, seed=11)
    angle = 123.3 * enc.rad_per_count * enc.gear_ratio
    plant.set_state(motor_angle_rad=angle)
    rng = random.Random(11)
    x = enc.sign * angle / (enc.rad_per_count * enc.gear_ratio)
    want = [math.floor(x + rng.gauss(0.0, sigma)) for _ in range(200)]
    assert [plant.encoder_count() for _ in range(200)] == want
    assert len(set(want)) > 1  # the noise moves the count at this size


def _servo_ku(p: ModularServoParams) -> float:
    return p.gain * p.motor_inertia_kg_m2 / p.tau_s  # Nm per unit input (bm = J/T)


def test_load_torque_counts_in_the_breakaway_of_a_rigid_servo() -> None:
    """Stuck while |ku u - T_l| <= fc, then J w' = ku u - T_l - fc - b w from rest."""
    p = ModularServoParams(coulomb_nm=2e-3)
    fc, ku = p.coulomb_nm, _servo_ku(p)
    b = p.motor_inertia_kg_m2 / p.tau_s
    plant = make_plant(RigConfig(model=p, drive=DriveParams(limit=1.0)), EncoderParams())
    plant.set_load_torque(0.5 * fc)
    u_hold = (fc + 0.5 * fc) / ku * 0.99  # ku u - T_l just below fc
    for u in (0.0, -0.4 * fc / ku, u_hold):
        plant.advance(1e-3, u)
        assert plant.motor_speed_rad_s == 0.0 and plant.state()["motor_stuck"]
    u = 3.0 * fc / ku
    for n in range(1, 101):
        plant.advance(1e-3, u)
        want = (ku * u - 0.5 * fc - fc) / b * (1.0 - math.exp(-n * 1e-3 / p.tau_s))
        assert plant.motor_speed_rad_s == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("dt", [3e-5, 0.37e-3])
def test_breakaway_through_the_drive_lag_is_the_closed_form(dt: float) -> None:
    """The lag makes the applied input U (1 - e^-t/L) cross fc/ku inside a step:
    t_b = -L ln(1 - fc / (ku U)); after it, with tau = t - t_b and T = J/b,
    w = w_inf (1 - (T e^-tau/T - L e^-tau/L) / (T - L)), w_inf = (ku U - fc) / b.
    dt below the grid step: every step is a Taylor piece, the switch found by the root."""
    lag = 0.02
    p = ModularServoParams(coulomb_nm=2e-3)
    fc, ku = p.coulomb_nm, _servo_ku(p)
    big_t = p.tau_s
    b = p.motor_inertia_kg_m2 / big_t
    rig = RigConfig(model=p, drive=DriveParams(limit=1.0, lag_s=lag))
    plant = make_plant(rig, EncoderParams())
    u = 2.0 * fc / ku
    t_b = -lag * math.log(1.0 - fc / (ku * u))
    w_inf = (ku * u - fc) / b
    t = 0.0
    while t < t_b + 0.02:
        plant.advance(dt, u)
        t += dt
        tau = t - t_b
        if tau <= -1e-9:
            want = 0.0
        elif tau < 1e-9:
            continue  # the step that holds the breakaway
        else:
            want = w_inf * (
                1.0 - (big_t * math.exp(-tau / big_t) - lag * math.exp(-tau / lag)) / (big_t - lag)
            )
        assert plant.motor_speed_rad_s == pytest.approx(want, rel=1e-8, abs=1e-10 * w_inf)
    assert not plant.state()["motor_stuck"]


def test_state_reports_the_deflection_of_whichever_coupling_has_the_backlash() -> None:
    """A chain with the dead zone in its second coupling (gear - load): the deflection the
    state reports is that coupling's, and the contact follows it."""
    delta = 0.01
    chain = Chain(
        names=("motor", "gear", "load"),
        inertias=(1e-3, 2e-3, 3e-3),
        dampings=(0.0, 0.0, 0.0),
        couplings=(Coupling(50.0), Coupling(20.0, 0.0, delta)),
    )
    plant = Plant(chain, DriveParams(limit=1.0), EncoderParams())
    plant.set_state(gear_angle_rad=0.3, load_angle_rad=0.3 - 0.5 * delta, motor_angle_rad=0.3)
    st = plant.state()
    assert st["backlash_deflection_rad"] == pytest.approx(0.5 * delta, rel=1e-12)
    assert st["backlash_contact"] == 0
    plant.set_state(load_angle_rad=0.3 + 2.0 * delta)
    st = plant.state()
    assert st["backlash_deflection_rad"] == pytest.approx(-2.0 * delta, rel=1e-12)
    assert st["backlash_contact"] == -1
    for _ in range(20):
        plant.advance(1e-3, 0.3)
        st = plant.state()
        assert st["backlash_deflection_rad"] == st["gear_angle_rad"] - st["load_angle_rad"]


# -- integrate: the Newton slope, a known switch into a region nothing leaves -------------


@pytest.mark.parametrize("t", [0.0, 0.3, 1.7])
def test_value_slope_is_the_polynomial_and_its_derivative(t: float) -> None:
    c = [0.5, -2.0, 0.25, 3.0, -1.5]
    want_v = sum(a * t**j for j, a in enumerate(c))
    want_d = sum(j * a * t ** (j - 1) for j, a in enumerate(c) if j)
    v, d = _value_slope(c, t)
    assert v == pytest.approx(want_v, rel=1e-14, abs=1e-15)
    assert d == pytest.approx(want_d, rel=1e-14, abs=1e-15)


@pytest.mark.parametrize("far_guard", [False, True])
def test_a_known_switch_into_a_region_nothing_leaves_is_the_closed_form(far_guard: bool) -> None:
    """z = [x, v, 1]: free flight while 1 - x >= 0, then a constant deceleration A with no
    guard (a known switch, the fast path to the grid point): x = 1 + v0 tau - A tau^2 / 2.
    With ``far_guard`` a second guard, 1000 - x, that never fails: the switch time is the
    first guard's root alone (on this coarse grid the Taylor order is 2, so any of the far
    guard's coefficients read as the first's higher terms would move it by ~1e-4 s)."""
    acc = 3.0
    free = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    brake = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -acc], [0.0, 0.0, 0.0]])
    guards = [[-1.0, 0.0, 1.0]] + ([[-1.0, 0.0, 1000.0]] if far_guard else [])
    flow = PiecewiseAffineFlow(
        [Region(free, np.array(guards)), Region(brake, np.zeros((0, 3)))],
        lambda *a: pytest.fail("a known switch went to the transition"),
        grid_step_s=0.01,
        grid_points=4,
        next_region=[[1] * len(guards), []],
    )
    x0, v0 = 0.91, 2.0  # x = 1 at t = 0.045: inside the second block's first interval
    z, region = np.array([x0, v0, 1.0]), 0
    t = 0.0
    for _ in range(5):
        z, region = flow.flow(z, region, 0.04)
        t += 0.04
        t1 = (1.0 - x0) / v0
        if t <= t1:
            x, v = x0 + v0 * t, v0
        else:
            x, v = 1.0 + v0 * (t - t1) - 0.5 * acc * (t - t1) ** 2, v0 - acc * (t - t1)
        assert region == (1 if t > t1 else 0)
        assert z[0] == pytest.approx(x, rel=1e-12) and z[1] == pytest.approx(v, rel=1e-12)
    assert flow.events == 1


def test_a_cached_step_length_carries_its_rounding_so_time_never_drifts() -> None:
    """A recurring odd length is integrated, once it has its own block, as its key's length
    (matched to 1e-9 of the grid step); the difference is carried into the next step. Free
    flight x = v t must hold after many such steps to half a key step, not drift by the
    key's error each step (1.23e-12 s here)."""
    free = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    flow = PiecewiseAffineFlow(
        [Region(free, np.zeros((0, 3)))], lambda *a: 0, grid_step_s=0.01, grid_points=8
    )
    dt = 0.0123456789012345  # key: 0.0123456789 s, 1.23e-12 s short
    key = round(dt * flow._key_scale)
    assert abs(key / flow._key_scale - dt) > 1e-12
    z, region = np.array([0.0, 1.0, 1.0]), 0
    for n in range(1, 401):
        z, region = flow.flow(z, region, dt)
        # the carry grows until the key moves: off by at most half a key step (0.5e-9 of
        # the grid step), plus rounding; without the carry, 1.23e-12 more every step
        assert abs(z[0] - n * dt) <= 0.5e-9 * 0.01 + 4e-15 * n, n
    assert key in flow._custom


def test_a_newton_iterate_on_a_stationary_point_bisects() -> None:
    """g(t) = -8 (t - 1/2)^3 on [0, 1]: the secant start is 1/2, where g and g' are both 0;
    the root is 1/2 (a slope of 0 must not be divided by)."""
    # a triple root: Newton is linear there (ratio 2/3), so its exit at a step of 1e-6 h
    # leaves a few 1e-6 h
    assert abs(_first_negative([1.0, -6.0, 12.0, -8.0], 1.0) - 0.5) <= 1e-5


@pytest.mark.parametrize("lim", [1.0, 0.25])
def test_a_command_at_the_limit_is_applied_unsaturated(lim: float) -> None:
    plant = make_plant(
        RigConfig(model=DcMotorParams(), drive=DriveParams(limit=lim)), EncoderParams()
    )
    for u in (lim, -lim):
        plant.advance(1e-3, u)
        assert not plant.drive_saturated and plant.applied_input == u
    for u in (math.nextafter(lim, 2.0), -math.nextafter(lim, 2.0)):
        plant.advance(1e-3, u)
        assert plant.drive_saturated and plant.applied_input == math.copysign(lim, u)


def _free_then_brake(acc: float = 3.0) -> PiecewiseAffineFlow:
    """z = [x, v, 1]: free flight while 1 - x >= 0, then constant deceleration (no guard)."""
    free = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    brake = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -acc], [0.0, 0.0, 0.0]])
    return PiecewiseAffineFlow(
        [Region(free, np.array([[-1.0, 0.0, 1.0]])), Region(brake, np.zeros((0, 3)))],
        lambda *a: pytest.fail("a known switch went to the transition"),
        grid_step_s=0.01,
        grid_points=4,
        next_region=[[1], []],
    )


@pytest.mark.parametrize("dt", [0.0237, 0.0537])
def test_recurring_odd_steps_through_a_known_switch_are_the_closed_form(dt: float) -> None:
    """Shorter than a block (0.04 s; its own block after a few uses, the switch at x = 1
    inside a cached step, in its first grid interval) and longer than one (never cached):
    x = t, then x = 1 + (t - 1) - A (t - 1)^2 / 2 from t = 1."""
    acc = 3.0
    flow = _free_then_brake(acc)
    z, region = np.array([0.0, 1.0, 1.0]), 0
    for n in range(1, int(1.5 / dt)):
        z, region = flow.flow(z, region, dt)
        t = n * dt
        x = t if t <= 1.0 else t - 0.5 * acc * (t - 1.0) ** 2
        assert region == (1 if t > 1.0 else 0)
        assert z[0] == pytest.approx(x, rel=1e-11, abs=1e-11), n
    assert flow.events == 1
    assert (round(dt * flow._key_scale) in flow._custom) == (dt < 0.04)
