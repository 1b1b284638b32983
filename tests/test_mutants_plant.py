"""Tests for mutants of plant_emulator/integrate.py and models.py that tests/test_plant_*.py
let survive (`make mutation`, docs/testing.md).

Expected values are closed forms written here: polynomial roots, the Taylor order of a
scalar exponential, and a piecewise-affine toy whose flow is known exactly (free flight at
speed v until x = 1, then a spring x'' = -w^2 (x - 1) beyond it, back to free flight when
x = 1 again); for the rig models, the chain's documented units and the two independent
state-space constructions of models.py (absolute angles vs deflections) against each other.
Each test builds its own objects (mutmut attributes only what runs inside a test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.encoder import EncoderParams
from plant_emulator.integrate import (
    CUSTOM_AFTER_USES,
    PiecewiseAffineFlow,
    Region,
    _first_negative,
    _leading_sign,
    taylor_order,
)
from plant_emulator.models import (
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

# -- _first_negative / _leading_sign: roots in closed form ---------------------------------


def test_no_root_when_the_end_is_not_negative() -> None:
    assert _first_negative([1.0, -1.0], 0.5) is None
    assert _first_negative([1.0, -1.0], 1.0) is None  # g(h) = 0: still in the region
    assert _first_negative([1.0, -1.0, 0.0], 2.0, g_end=0.25) is None  # g_end is trusted


def test_a_guard_already_negative_fails_at_zero() -> None:
    assert _first_negative([-0.5, 1.0, 0.0], 1.0, g_end=-0.1) == 0.0


def test_on_the_edge_and_leaving_fails_at_zero() -> None:
    """g(0) = 0 and the first significant coefficient is negative: leaving now."""
    assert _first_negative([0.0, -1.0, 0.5], 1.0) == 0.0
    assert _first_negative([0.0, 0.0, -1.0, 3.0], 0.1) == 0.0
    # a slope too small to matter on [0, h] is skipped: the curvature decides (leaving)
    assert _first_negative([0.0, 1e-20, -1.0], 1.0) == 0.0


# integrate.py's exit test: a last step below 1e-6 h (a bisection step may end it, so the
# root is good to about 1e-6 h, the accuracy the switch needs: the state moves by O(dt^2))
ROOT_TOL = 1e-6


@pytest.mark.parametrize(
    "c,h,root",
    [
        ([0.0, 1.0, -2.0], 1.0, 0.5),  # on the edge, entering: the quadratic's other root
        ([0.0, 0.5, -1.0], 1.0, 0.5),  # entering with a slope below 1
        ([0.0, 1.0, 0.0, -8.0], 1.0, 1.0 / math.sqrt(8.0)),  # no quadratic part: bisection start
        ([1.0, -3.0, 2.0], 0.9, 0.5),  # (1 - t)(1 - 2t)
        ([2.0, 0.0, 0.0, -1.0], 2.0, 2.0 ** (1.0 / 3.0)),
        ([1.0, 1.0, -1.0, -1.0, 0.0, 0.0], 1.5, 1.0),  # (1 + t)^2 (1 - t)
    ],
)
def test_roots_are_the_closed_form(c, h, root) -> None:
    assert abs(_first_negative(c, h) - root) <= ROOT_TOL * h


@pytest.mark.parametrize("h", [1e-9, 1e-5, 1.0, 1e3])
def test_the_root_scales_with_the_interval(h: float) -> None:
    """g(t) = p(t/h): the root is at the same fraction of h (here 1/sqrt 2) for any h."""
    p = [1.0, 0.0, -2.0, 0.0]  # 1 - 2 u^2, root at u = 1/sqrt(2)
    c = [a / h**j for j, a in enumerate(p)]
    p3 = [0.5, 0.25, 0.0, -1.0]  # no usable quadratic start: Newton from the secant
    c3 = [a / h**j for j, a in enumerate(p3)]
    u3 = np.roots(p3[::-1])
    u3 = min(float(r.real) for r in u3 if abs(r.imag) < 1e-12 and 0 < r.real < 1)
    assert abs(_first_negative(c, h) - h / math.sqrt(2.0)) <= ROOT_TOL * h
    assert abs(_first_negative(c3, h) - h * u3) <= ROOT_TOL * h


def test_leading_sign() -> None:
    assert _leading_sign([0.0, 0.0], 1.0) == 1.0  # nothing significant: entering
    assert _leading_sign([0.5, -1.0], 1.0) == 1.0
    assert _leading_sign([-0.5, 1.0], 1.0) == -1.0
    assert _leading_sign([1e-20, -1.0], 1.0) == -1.0  # below 1e-13 of the largest term
    assert _leading_sign([1e-3, -1.0], 1e-9) == 1.0  # h^j weights: the slope dominates


# -- taylor_order: scalar exponential ------------------------------------------------------


@pytest.mark.parametrize("lam,h", [(10.0, 0.5), (-3.0, 0.25), (0.5, 2.0)])
def test_taylor_order_of_a_scalar_exponential(lam: float, h: float) -> None:
    """The first j with (lam h)^j / j! <= tol * e^(lam h) (row scale |expm| = e^(lam h))."""
    tol = 1e-17
    x = lam * h
    want = next(j for j in range(1, 80) if abs(x) ** j / math.factorial(j) <= tol * math.exp(x))
    assert taylor_order(np.array([[lam]]), h, tol=tol, max_order=80) == want


def test_taylor_order_refuses_a_step_too_long() -> None:
    with pytest.raises(ValueError, match="did not converge"):
        taylor_order(np.array([[-50.0]]), 1.0, max_order=20)


# -- PiecewiseAffineFlow on a toy with a closed form ---------------------------------------

W = 2.0  # spring beyond x = 1: x'' = -W^2 (x - 1)
S = 0.01  # grid step


def _m_free() -> np.ndarray:
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def _m_spring() -> np.ndarray:
    return np.array([[0.0, 1.0, 0.0], [-(W**2), 0.0, W**2], [0.0, 0.0, 0.0]])


def _m_push() -> np.ndarray:  # region 2 of the two-guard toy: a constant push, distinct
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 50.0], [0.0, 0.0, 0.0]])


def _toy(known: bool, guard_first: bool = False, grid_points: int = 8):
    """Region 0 free (guard 1 - x), region 1 spring (guard x - 1). guard_first: region 0
    also has a guard x + 100 that never fails, listed first and with no known switch."""
    g_free = [[-1.0, 0.0, 1.0]]
    nxt0 = [1]
    if guard_first:
        g_free = [[1.0, 0.0, 100.0], *g_free]
        nxt0 = [None, 1]
    regions = [
        Region(_m_free(), np.array(g_free)),
        Region(_m_spring(), np.array([[1.0, 0.0, -1.0]])),
    ]
    seen = []

    def transition(region: int, guard: int, z: np.ndarray) -> int:
        seen.append((region, guard))
        return 1 - region

    flow = PiecewiseAffineFlow(
        regions,
        transition,
        grid_step_s=S,
        grid_points=grid_points,
        next_region=[nxt0, [0]] if known else None,
    )
    return flow, seen


def _exact(x0: float, v0: float, t: float) -> tuple[float, float, int]:
    """The toy from x0 < 1 at speed v0 > 0: (x, v, region) at time t."""
    t1 = (1.0 - x0) / v0
    if t <= t1:
        return x0 + v0 * t, v0, 0
    t2 = t1 + math.pi / W
    if t <= t2:
        tau = t - t1
        return 1.0 + v0 / W * math.sin(W * tau), v0 * math.cos(W * tau), 1
    return 1.0 - v0 * (t - t2), -v0, 0


def _z(x: float, v: float) -> np.ndarray:
    return np.array([x, v, 1.0])


def _check(z, region, x0, v0, t, rel=1e-10) -> None:
    x, v, r = _exact(x0, v0, t)
    assert region == r, t
    assert z[0] == pytest.approx(x, rel=rel, abs=rel)
    assert z[1] == pytest.approx(v, rel=rel, abs=rel * abs(v0))


def test_bad_grid_is_refused() -> None:
    regions = [Region(_m_free(), np.zeros((0, 3)))]
    for step, points in ((0.0, 4), (-S, 4), (S, 0)):
        with pytest.raises(ValueError, match="grid_step_s must be > 0 and grid_points >= 1"):
            PiecewiseAffineFlow(regions, lambda *a: 0, grid_step_s=step, grid_points=points)


@pytest.mark.parametrize("known", [True, False])
@pytest.mark.parametrize("guard_first", [False, True])
def test_the_toy_against_its_closed_form(known: bool, guard_first: bool) -> None:
    """A fresh flow, steps of whole blocks, single grid steps and odd lengths, through both
    switches; with the switches known (fast path) or decided by the transition."""
    flow, seen = _toy(known, guard_first)
    x0, v0 = 0.2, 1.0
    z, region, t = _z(x0, v0), 0, 0.0
    for dt in [0.08, 0.013, 0.01, 0.3, 0.0457] * 12:
        z, region = flow.flow(z, region, dt)
        t += dt
        _check(z, region, x0, v0, t)
    assert t > (1.0 - x0) / v0 + math.pi / W  # both switches were passed
    assert flow.events == 2
    g = 1 if guard_first else 0
    assert seen == ([] if known else [(0, g), (1, 0)])


def test_a_known_switch_takes_the_fast_path_to_the_grid_point() -> None:
    """The interval start state, the guard's value at the interval end: the state at the
    grid point in the new region (one polynomial in the switch time)."""
    flow, _ = _toy(known=True)
    x0, v0 = 0.995, 1.0  # crosses x = 1 at t = 0.005, inside the first grid interval
    z = _z(x0, v0)
    end = 1.0 - (x0 + v0 * S)
    done = flow._fast_switch(z, 0, 0, [end])
    assert done is not None
    z1, region = done
    _check(z1, region, x0, v0, S)


def test_two_known_guards_failing_in_one_interval_take_the_earlier_root() -> None:
    """Free flight with guards 1 - x (to the spring) and 1.5 - x (to a push region), listed
    in either order, both failing in one grid interval: the switch is at x = 1."""
    x0, v0 = 0.7, 100.0  # x = 1 at 3 ms, x = 1.5 at 8 ms: one 10 ms grid interval
    for order in ((0, 1), (1, 0)):
        guards = [[-1.0, 0.0, 1.0], [-1.0, 0.0, 1.5]]
        dest = [1, 2]
        regions = [
            Region(_m_free(), np.array([guards[i] for i in order])),
            Region(_m_spring(), np.array([[1.0, 0.0, -1.0]])),
            Region(_m_push(), np.zeros((0, 3))),
        ]
        flow = PiecewiseAffineFlow(
            regions,
            lambda *a: pytest.fail("a known switch went to the transition"),
            grid_step_s=S,
            grid_points=4,
            next_region=[[dest[i] for i in order], [0], []],
        )
        z, region = flow.flow(_z(x0, v0), 0, 0.02)
        _check(z, region, x0, v0, 0.02)


def test_a_recurring_odd_step_gets_its_own_block_and_the_same_flow() -> None:
    """integrate.py: a length that is not whole grid steps is integrated the general way
    until its CUSTOM_AFTER_USES-th use, which builds one block for it; the flow (through
    the switch at x = 1, inside a cached step) stays the closed form."""
    flow, _ = _toy(known=True)
    x0, v0 = 0.0, 1.0
    z, region, t = _z(x0, v0), 0, 0.0
    dt = 0.0425
    key = round(dt * flow._key_scale)
    for n in range(1, 80):
        z, region = flow.flow(z, region, dt)
        t += dt
        _check(z, region, x0, v0, t)
        assert (key in flow._custom) == (n >= CUSTOM_AFTER_USES), n
    blk = flow._custom[key]
    assert len(blk) == 2 and all(isinstance(b, np.ndarray) for b in blk)
    # Phi(dt) of the free region, then its guard at grid points 1..4 and at dt
    assert blk[0].shape == (3 + 4 + 1, 3)


def test_the_same_odd_step_split_or_whole_gives_one_flow() -> None:
    """Recurring steps of 4.25 grid steps (cached after a few uses) match the same time in
    whole 0.085 s steps, across the switch."""
    a, _ = _toy(known=True, grid_points=16)
    b, _ = _toy(known=True, grid_points=16)
    za, ra, zb, rb = _z(0.1, 1.0), 0, _z(0.1, 1.0), 0
    for _ in range(30):
        za, ra = a.flow(za, ra, 0.0425)
        za, ra = a.flow(za, ra, 0.0425)
        zb, rb = b.flow(zb, rb, 0.085)
        assert ra == rb
        assert np.allclose(za, zb, rtol=1e-11, atol=1e-11)


# -- models.py -----------------------------------------------------------------------------


@pytest.mark.parametrize("unit,want", [("volts", "V"), ("normalised", "normalised")])
def test_every_model_reports_its_input_unit(unit: str, want: str) -> None:
    dc = chain_from_params(DcMotorParams(input_unit=unit))
    assert dc.input_unit == want
    for backlash in (False, True):
        servo = chain_from_params(ModularServoParams(input_unit=unit, backlash=backlash))
        assert servo.input_unit == want
    assert chain_from_params(ThreeInertiaParams()).input_unit == "Nm"


def test_chain_descriptions_and_the_rigid_time_constant() -> None:
    three = chain_from_params(ThreeInertiaParams())
    assert three.description.startswith("Ma & Hori three-inertia")
    assert three.input_gain == 1.0
    dc = chain_from_params(DcMotorParams())
    assert dc.description.startswith("DC motor k/(T s + 1)")
    p = ModularServoParams(damping_module=True, inertia_load=True)
    rigid = chain_from_params(p)
    assert rigid.description.startswith("modular servo, rigid: motor + damping + inertia")
    bm = p.motor_inertia_kg_m2 / p.tau_s
    j = p.motor_inertia_kg_m2 + p.load_inertia_kg_m2
    assert rigid.extra["time_constant_s"] == pytest.approx(j / (bm + p.damping_nm_s_rad))
    geared = chain_from_params(ModularServoParams(backlash=True, damping_module=True))
    assert geared.description.startswith("modular servo: motor -(backlash)- load + damping")


def test_linear_matrices_shapes_are_the_documented_ones() -> None:
    """(A, B, E) of x' = A x + B u + E [T_l, 1]: E has two columns."""
    for chain in (
        chain_from_params(ThreeInertiaParams()),
        chain_from_params(DcMotorParams(), DriveParams(lag_s=0.002)),
    ):
        nx = 2 * chain.n_inertias + (1 if chain.lag_s > 0 else 0)
        a, b, e = linear_matrices(chain)
        assert a.shape == (nx, nx) and b.shape == (nx,) and e.shape == (nx, 2)


def test_linear_model_with_coupling_damping_matches_the_absolute_angle_model() -> None:
    """linear_model (speeds and deflections) and linear_matrices (absolute angles) are two
    constructions of one chain: the same frequency response from command to motor speed,
    with viscous damping to ground and in both couplings."""
    p = ThreeInertiaParams(bm=2e-3, bg=3e-3, bl=5e-3, cg=0.04, cs=0.07)
    chain = chain_from_params(p)
    a1, b1, c1, d1 = linear_model(chain)
    a2, b2, _ = linear_matrices(chain, 1)
    c2 = np.zeros(a2.shape[0])
    c2[1] = 1.0
    for w in (0.3, 10.0, 200.0, 2000.0, 2500.0, 9000.0):
        s = 1j * w
        h1 = (c1 @ np.linalg.solve(s * np.eye(a1.shape[0]) - a1, b1))[0, 0] + d1[0, 0]
        h2 = c2 @ np.linalg.solve(s * np.eye(a2.shape[0]) - a2, b2 * chain.input_scale)
        assert h1 == pytest.approx(h2, rel=1e-9), w


def test_make_plant_passes_the_grid_and_the_known_switches() -> None:
    """The grid it is given; backlash edges and break-away as known switches (the fast path
    of integrate.py), the slide-to-stop as the transition's decision."""
    rig = RigConfig(model=ThreeInertiaParams(coulomb_nm=0.05))
    plant = make_plant(rig, EncoderParams(), grid_points=4, grid_step_s=2.5e-5)
    flow = plant._flow
    assert flow.k_max == 4 and flow.s == 2.5e-5
    known = {
        (r, i)
        for r, kinds in enumerate(plant._guard_kind)
        for i, (kind, _) in enumerate(kinds)
        if kind in ("b", "f")
    }
    assert set(flow._switch) == known
    assert any(plant._guard_kind[r][i][0] == "b" for r, i in known)
    assert any(plant._guard_kind[r][i][0] == "f" for r, i in known)


@pytest.mark.parametrize("w0", [-100.0, 100.0])
def test_set_state_picks_the_sliding_direction(w0: float) -> None:
    """Coast-down from either sign: w(t) = (w0 + sgn(w0) fc/b) e^(-t/T) - sgn(w0) fc/b."""
    p = ModularServoParams()
    b = p.motor_inertia_kg_m2 / p.tau_s
    fc = 2e-3
    rig = RigConfig(model=ModularServoParams(coulomb_nm=fc), drive=DriveParams(limit=1.0))
    plant = make_plant(rig, EncoderParams())
    plant.set_state(motor_speed_rad_s=w0)
    assert not plant.state()["motor_stuck"]
    sg = math.copysign(1.0, w0)
    for n in range(1, 40):
        plant.advance(1e-3, 0.0)
        t = n * 1e-3
        want = (w0 + sg * fc / b) * math.exp(-t / p.tau_s) - sg * fc / b
        assert plant.motor_speed_rad_s == pytest.approx(want, rel=1e-10)
    plant.set_state(motor_speed_rad_s=0.0)
    assert plant.state()["motor_stuck"]
