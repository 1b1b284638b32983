"""The nonlinear three-inertia plant against an independent solver, and energy.

The reference is written here from the paper's equations, not from the plant code: a plain
right-hand side integrated by scipy's DOP853 (rtol 1e-13, atol 1e-15) with terminal
events at the dead-zone edges, restarted in the new region at each event, the input held
over each 1 ms period.

Horizons are short (<= 0.2 s) on purpose: the undamped system with backlash is chaotic;
two solutions that differ by 1e-10 grow apart about e-fold every 20-25 ms (measured: the
plant vs DOP853 at rtol 1e-13 differ by 2e-10 rad/s after 50 ms, 2e-7 after 200 ms and by
the whole signal after 500 ms; DOP853 at rtol 1e-12 vs 1e-13 does the same). No solver can
be compared point-wise beyond that, so long runs are checked through invariants (energy).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from drivers.encoder import EncoderParams
from plant_emulator.models import make_plant
from plant_emulator.params import RigConfig, ThreeInertiaParams

JM, JG, JL, KG, KS = 0.0007, 0.0034, 0.0029, 3000.0, 198.49  # Ma & Hori Table 1
DELTA = math.radians(0.5)
DT = 1e-3
NAMES = [f"{b}_{q}" for b in ("motor", "gear", "load") for q in ("angle_rad", "speed_rad_s")]


def _rhs(t: float, x: np.ndarray, u: float, side: int) -> list[float]:
    tm, wm, tg, wg, tl, wl = x
    mesh = KG * (tm - tg - side * DELTA) if side else 0.0
    shaft = KS * (tg - tl)
    return [wm, (u - mesh) / JM, wg, (mesh - shaft) / JG, wl, shaft / JL]


def _edge_events(side: int):
    def hi(t, y, *a):
        return y[0] - y[2] - DELTA

    def lo(t, y, *a):
        return y[0] - y[2] + DELTA

    hi.terminal = lo.terminal = True
    if side == 1:
        hi.direction = -1
        return [hi], [0]
    if side == -1:
        lo.direction = 1
        return [lo], [0]
    hi.direction, lo.direction = 1, -1
    return [hi, lo], [1, -1]


def dop853_reference(us, x0=None, rtol=1e-13, atol=1e-15, max_step=np.inf):
    """States after each held input; and the number of edge crossings."""
    x = np.zeros(6) if x0 is None else np.asarray(x0, float).copy()
    d = x[0] - x[2]
    side = 1 if d > DELTA else (-1 if d < -DELTA else 0)
    out, crossings = [], 0
    for k, u in enumerate(us):
        t0, t1 = k * DT, (k + 1) * DT
        while t0 < t1:
            evs, nxt = _edge_events(side)
            sol = solve_ivp(
                _rhs,
                (t0, t1),
                x,
                method="DOP853",
                args=(u, side),
                rtol=rtol,
                atol=atol,
                events=evs,
                max_step=max_step,
            )
            if sol.status == 1:
                i = next(i for i, te in enumerate(sol.t_events) if len(te))
                x, t0, side = sol.y_events[i][0].copy(), sol.t_events[i][0], nxt[i]
                crossings += 1
            else:
                x, t0 = sol.y[:, -1].copy(), t1
        out.append(x.copy())
    return np.array(out), crossings


def run_plant(us, *, grid_points=16, x0=None, rig=None):
    plant = make_plant(
        rig or RigConfig(), EncoderParams(), grid_step_s=DT / grid_points, grid_points=grid_points
    )
    if x0 is not None:
        plant.set_state(**dict(zip(NAMES, x0, strict=True)))
    rows = []
    for u in us:
        plant.advance(DT, u)
        st = plant.state()
        rows.append([st[n] for n in NAMES])
    return np.array(rows), plant


def sine_torque(n: int, amp: float = 3.0, hz: float = 10.0) -> list[float]:
    return [amp * math.sin(2 * math.pi * hz * k * DT) for k in range(n)]


SCENARIOS = {
    # 10 Hz torque reversals: the motor crosses the gap ~400 times per second
    "sine_10hz": sine_torque(150),
    # torque reversing every 7 ms at the drive limit
    "square_3.84": [3.84 * (1 if (k // 7) % 2 else -1) for k in range(150)],
    # a held random torque per period (seeded)
    "random": list(np.random.default_rng(1).uniform(-3.84, 3.84, 150)),
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_matches_dop853_with_events(name: str) -> None:
    us = SCENARIOS[name]
    ref, crossings = dop853_reference(us)
    got, plant = run_plant(us)
    # many crossings per second, the same number in both
    assert crossings / (len(us) * DT) > 200
    assert plant.events == crossings
    # DOP853 at rtol 1e-13 is itself good to ~1e-8 rad/s in speed and ~1e-11 rad in angle
    # over 150 ms here (its difference to rtol 1e-12 is ~1e-7 rad/s); 20x margin
    err = np.abs(got - ref)
    assert err[:, 0::2].max() < 2e-9, err[:, 0::2].max()
    assert err[:, 1::2].max() < 2e-6, err[:, 1::2].max()


def test_difference_to_dop853_shrinks_with_its_tolerance() -> None:
    """The plant is exact up to rounding: the gap to DOP853 is DOP853's own error."""
    us = SCENARIOS["sine_10hz"][:100]
    got, _ = run_plant(us)
    errs = []
    for rtol in (1e-7, 1e-9, 1e-11, 1e-13):
        ref, _ = dop853_reference(us, rtol=rtol, atol=rtol * 1e-2)
        errs.append(np.abs(got[:, 1] - ref[:, 1]).max())
    # every tighter tolerance brings the reference closer to the plant (measured: 1.4e-4,
    # 1.3e-5, 8.8e-7, 1.6e-9 rad/s); over the sweep at least 1e4 closer
    for coarse, fine in zip(errs, errs[1:], strict=False):
        assert fine < coarse / 3, errs
    assert errs[-1] < errs[0] * 1e-4, errs


def _grazing_start(u: float, depth_rad: float) -> np.ndarray:
    """In contact, accelerating under u, plus a pure mesh-mode oscillation whose minimum
    dips ``depth_rad`` into the gap once per mesh period (about 2.76 ms)."""
    jt = JM + JG + JL
    acc = u / jt
    t_mesh = u - JM * acc  # torque through the mesh
    t_shaft = JL * acc
    mass = np.diag([JM, JG, JL])
    stiff = np.array([[KG, -KG, 0], [-KG, KG + KS, -KS], [0, -KS, KS]])
    w2, vecs = np.linalg.eig(np.linalg.solve(mass, stiff))
    phi = vecs[:, int(np.argmax(w2))]
    phi = phi / (phi[0] - phi[1])  # unit mesh deflection
    amp = t_mesh / KG + depth_rad
    theta = np.array([DELTA + t_mesh / KG + t_shaft / KS, t_shaft / KS, 0.0]) + amp * phi
    return np.array([theta[0], 0.0, theta[1], 0.0, theta[2], 0.0])


def test_grazing_contacts_converge_with_grid_step() -> None:
    """Gap excursions of ~100 us: a grid step longer than that can miss some (the
    documented limitation); from s = 62.5 us (the default) on, every one is caught and
    the plant agrees with DOP853 to its tolerance."""
    us = [1.0] * 20
    x0 = _grazing_start(1.0, 2e-6)
    # max_step 5 us so that DOP853's own event detection cannot step over an excursion
    ref, crossings = dop853_reference(us, x0=x0, max_step=5e-6)
    assert crossings >= 10  # >= 5 excursions, in and out
    errs = {}
    events = {}
    for k in (1, 2, 4, 16, 32):
        got, plant = run_plant(us, grid_points=k, x0=x0)
        errs[k] = np.abs(got[:, 1] - ref[:, 1]).max()
        events[k] = plant.events
    assert events[16] == events[32] == crossings
    assert errs[16] < 1e-7 and errs[32] < 1e-7, errs
    assert events[1] < crossings and errs[1] > 100 * errs[16], (errs, events)


def _energy(x: np.ndarray) -> float:
    tm, wm, tg, wg, tl, wl = x
    d = tm - tg
    gap = max(abs(d) - DELTA, 0.0)
    return 0.5 * (JM * wm**2 + JG * wg**2 + JL * wl**2 + KG * gap**2 + KS * (tg - tl) ** 2)


def test_energy_conserved_without_damping_over_10_s() -> None:
    """Zero input, zero damping, rattling through the gap: energy stays put.

    Each step is an exact flow, but its matrix exponential is good to ~1e-14 (scipy's expm,
    plant_emulator/integrate.py), a bias consistent with the drift over 10 000 steps: measured max
    |dE|/E0 = 1.3e-10 over 10 s and 9 641 crossings (docs/plant.md). The README says
    "to 1e-10", which that rounds down; stated tolerance 2e-10 (it was 1e-9). Energy is
    computed here, not by the plant."""
    plant = make_plant(RigConfig(), EncoderParams())
    plant.set_state(motor_speed_rad_s=20.0, gear_speed_rad_s=-5.0, load_speed_rad_s=3.0)
    x = np.array([plant.state()[n] for n in NAMES])
    e0 = _energy(x)
    worst = 0.0
    for _ in range(10_000):
        plant.advance(DT, 0.0)
        st = plant.state()
        worst = max(worst, abs(_energy(np.array([st[n] for n in NAMES])) - e0) / e0)
    assert plant.events > 1000  # it really rattles
    assert abs(plant.energy_j() - e0) / e0 < 2e-10
    assert worst < 2e-10, worst


def test_energy_only_decreases_with_damping() -> None:
    rig = RigConfig(model=ThreeInertiaParams(bm=1e-3, bg=1e-3, bl=1e-3, cg=0.05, cs=0.01))
    plant = make_plant(rig, EncoderParams())
    plant.set_state(motor_speed_rad_s=20.0, gear_speed_rad_s=-5.0, load_speed_rad_s=3.0)
    prev = plant.energy_j()
    e0 = prev
    for _ in range(2000):
        plant.advance(DT, 0.0)
        e = plant.energy_j()
        # rounding allowance 1e-12 relative; a damped system never gains energy
        assert e <= prev * (1 + 1e-12) + 1e-18
        prev = e
    assert prev < 0.5 * e0  # and it really lost energy


def test_any_step_length_gives_the_same_trajectory() -> None:
    """Realtime emulation advances by arbitrary dt: 0.37 ms, 1 ms, 2.5 ms and 50 us steps
    land on the same state at 185 ms (exact flow; only rounding differs)."""
    u = 2.0
    final = []
    for dt, n in ((0.37e-3, 500), (1e-3, 185), (2.5e-3, 74), (0.05e-3, 3700)):
        plant = make_plant(RigConfig(), EncoderParams())
        for _ in range(n):
            plant.advance(dt, u)
        assert plant.time_s == pytest.approx(0.185, abs=1e-12)
        final.append(plant.motor_speed_rad_s)
        assert plant.events > 5
    # 185 ms of rattling: chaotic growth amplifies ~1e-14 rounding by ~1e4-1e5
    assert max(final) - min(final) < 1e-7, final


def test_recurring_split_steps_match_whole_periods() -> None:
    """The emulator in immediate mode advances 0.2 ms then 0.8 ms per cycle (computation
    delay); after a few cycles those lengths get their own precomputed blocks. With the
    same input in both parts, the states at each 1 ms must equal 1 ms steps."""
    us = SCENARIOS["sine_10hz"][:100]
    split = make_plant(RigConfig(), EncoderParams())
    whole = make_plant(RigConfig(), EncoderParams())
    worst = 0.0
    for u in us:
        split.advance(0.2e-3, u)
        split.advance(0.8e-3, u)
        whole.advance(1e-3, u)
        worst = max(worst, abs(split.motor_speed_rad_s - whole.motor_speed_rad_s))
    flow = split._flow
    for t in (0.2e-3, 0.8e-3):  # both lengths were cached (and some remainders after switches)
        assert round(t * flow._key_scale) in flow._custom
    assert split.events == whole.events > 30
    # different products of exact flows: rounding, grown by the chaos over 100 ms
    assert worst < 1e-8, worst


def test_damped_model_with_load_torque_matches_dop853() -> None:
    """Viscous damping at every inertia and in both springs (mesh damping acts in contact
    only: the torque jumps at the edges), and a load torque: the same agreement."""
    bm, bg, bl, cg, cs, t_load = 2e-3, 1e-3, 3e-3, 0.02, 0.01, 0.3

    def rhs(t, x, u, side):
        tm, wm, tg, wg, tl, wl = x
        mesh = KG * (tm - tg - side * DELTA) + cg * (wm - wg) if side else 0.0
        shaft = KS * (tg - tl) + cs * (wg - wl)
        return [
            wm,
            (u - mesh - bm * wm) / JM,
            wg,
            (mesh - shaft - bg * wg) / JG,
            wl,
            (shaft - t_load - bl * wl) / JL,
        ]

    us = SCENARIOS["sine_10hz"]
    x, side, ref, crossings = np.zeros(6), 0, [], 0
    for k, u in enumerate(us):
        t0, t1 = k * DT, (k + 1) * DT
        while t0 < t1:
            evs, nxt = _edge_events(side)
            sol = solve_ivp(
                rhs,
                (t0, t1),
                x,
                method="DOP853",
                args=(u, side),
                rtol=1e-13,
                atol=1e-15,
                events=evs,
            )
            if sol.status == 1:
                i = next(i for i, te in enumerate(sol.t_events) if len(te))
                x, t0, side = sol.y_events[i][0].copy(), sol.t_events[i][0], nxt[i]
                crossings += 1
            else:
                x, t0 = sol.y[:, -1].copy(), t1
        ref.append(x.copy())
    rig = RigConfig(
        model=ThreeInertiaParams(bm=bm, bg=bg, bl=bl, cg=cg, cs=cs, load_torque_nm=t_load)
    )
    got, plant = run_plant(us, rig=rig)
    assert plant.events == crossings > 30
    err = np.abs(got - np.array(ref))
    # as for the undamped scenarios: DOP853's own error, 20x margin
    assert err[:, 0::2].max() < 2e-9, err[:, 0::2].max()
    assert err[:, 1::2].max() < 2e-6, err[:, 1::2].max()


def _coulomb_reference(us, fc, max_step=np.inf):
    """DOP853 with events for backlash and stick-slip Coulomb friction at the motor."""

    def mesh_torque(x, side):
        return KG * (x[0] - x[2] - side * DELTA) if side else 0.0

    def rhs(t, x, u, side, f):
        tm, wm, tg, wg, tl, wl = x
        mesh = mesh_torque(x, side)
        shaft = KS * (tg - tl)
        dwm = 0.0 if f == 0 else (u - mesh - f * fc) / JM
        return [wm if f else 0.0, dwm, wg, (mesh - shaft) / JG, wl, shaft / JL]

    def events(side, f, u, nudge):
        evs, actions = _edge_events(side)
        evs = list(evs)
        actions = [("side", a) for a in actions]
        if f and nudge:
            pass  # just started to slide from rest: no stop event for the first 1e-9 s
        elif f:

            def stop(t, y, *a):
                return y[1]

            stop.terminal, stop.direction = True, -f
            evs.append(stop)
            actions.append(("stop", 0))
        else:

            def slip_pos(t, y, *a):
                return u - mesh_torque(y, side) - fc

            def slip_neg(t, y, *a):
                return u - mesh_torque(y, side) + fc

            slip_pos.terminal = slip_neg.terminal = True
            slip_pos.direction, slip_neg.direction = 1, -1
            evs += [slip_pos, slip_neg]
            actions += [("f", 1), ("f", -1)]
        return evs, actions

    # scipy finds an event at the start of an interval when its function starts at 0 and
    # moves the wrong way by rounding; a motor that starts to slide from rest (speed exactly
    # 0) is therefore integrated for 1e-9 s before its stop event is armed
    x, side, f, out, switches = np.zeros(6), 0, 0, [], 0
    nudge_until = -1.0
    for k, u in enumerate(us):
        t0, t1 = k * DT, (k + 1) * DT
        if f == 0 and abs(u - mesh_torque(x, side)) > fc:  # the new input breaks it loose
            f = 1 if u - mesh_torque(x, side) > 0 else -1
            nudge_until = t0 + 1e-9
        while t0 < t1:
            nudge = t0 < nudge_until
            evs, actions = events(side, f, u, nudge)
            t_end = min(t1, nudge_until) if nudge else t1
            sol = solve_ivp(
                rhs,
                (t0, t_end),
                x,
                method="DOP853",
                args=(u, side, f),
                rtol=1e-13,
                atol=1e-15,
                events=evs,
                max_step=max_step,
            )
            if sol.status != 1:
                x, t0 = sol.y[:, -1].copy(), t_end
                continue
            i = next(i for i, te in enumerate(sol.t_events) if len(te))
            x, t0 = sol.y_events[i][0].copy(), sol.t_events[i][0]
            kind, val = actions[i]
            switches += 1
            if kind == "side":
                side = val
            elif kind == "f":
                f = val
                nudge_until = t0 + 1e-9
            else:  # motor speed reached zero: stick, or slide the other way
                x[1] = 0.0
                tnet = u - mesh_torque(x, side)
                f = 0 if abs(tnet) <= fc else (1 if tnet > 0 else -1)
                nudge_until = t0 + 1e-9
        out.append(x.copy())
    return np.array(out), switches


def test_coulomb_stick_slip_with_backlash_matches_dop853() -> None:
    """Stick-slip at the motor through the torque reversals, with the backlash rattling.

    The reference needs max_step 20 us: without it DOP853 stepped over a gap excursion that
    began exactly at an edge (its event function started at 0) and went on in the wrong
    region; the plant had located it (checked: with the cap both agree to 1e-8 rad/s)."""
    fc = 0.8
    us = [2.0 * math.sin(2 * math.pi * 10 * k * DT) for k in range(200)]
    ref, switches = _coulomb_reference(us, fc, max_step=2e-5)
    got, plant = run_plant(us, rig=RigConfig(model=ThreeInertiaParams(coulomb_nm=fc)))
    assert plant.events == switches > 50
    stuck_steps = int(np.sum(ref[:, 1] == 0.0))
    assert stuck_steps > 10 and stuck_steps == int(np.sum(got[:, 1] == 0.0))
    err = np.abs(got - ref)
    # the same DOP853 floor as without friction; 20x margin
    assert err[:, 0::2].max() < 2e-9, err[:, 0::2].max()
    assert err[:, 1::2].max() < 2e-6, err[:, 1::2].max()
