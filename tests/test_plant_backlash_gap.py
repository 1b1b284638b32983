"""How long the backlash gap takes to close, against the closed form, for both rigs with a gap.

The dead zone is +-delta (``backlash_deg`` is its half width, docs/papers.md Table 1 and
plant_emulator/params.py): in the gap the motor side turns alone, so under a constant input
from rest it is a free inertia J with viscous damping b (b = 0: theta = F t^2 / (2 J);
b > 0: theta = (F/b) (t - tau (1 - e^(-t/tau))), tau = J/b), F the torque. Starting centred
it closes the gap at deflection +delta (distance delta), starting at the far edge -delta it
crosses the whole gap 2 delta. The closing time t* solves theta(t*) = distance.

Tolerance: each region's flow is exact (expm of the region's generator, rounding only) and
a switch is located to rounding of the grid step (docs/plant.md); an arbitrary step length
is integrated to ~3e-14 s. So the plant must be out of contact at t* (1 - 1e-9) and in
contact at t* (1 + 1e-9) (1e-9 of t* is 3-20 ps, a thousand times that), and the motor angle
just before must match theta(t) to 1e-12 relative. Doubling delta moves t* by sqrt(2)
undamped (less with damping), halving it by 1/sqrt(2): far outside either bound.
"""

from __future__ import annotations

import math

import pytest
from scipy.optimize import brentq

from drivers.encoder import EncoderParams
from plant_emulator.models import make_plant
from plant_emulator.params import DriveParams, ModularServoParams, RigConfig, ThreeInertiaParams

EPS = 1e-9


def _theta(t: float, force: float, j: float, b: float) -> float:
    """Angle of a free inertia J, damping b, torque F, from rest at 0."""
    if b == 0.0:
        return force * t * t / (2.0 * j)
    tau = j / b
    return force / b * (t + tau * math.expm1(-t / tau))


def _omega(t: float, force: float, j: float, b: float) -> float:
    if b == 0.0:
        return force * t / j
    return -force / b * math.expm1(-t * b / j)


def _closing_time(distance: float, force: float, j: float, b: float) -> float:
    hi = 1e-6
    while _theta(hi, force, j, b) < distance:
        hi *= 2.0
    return brentq(lambda t: _theta(t, force, j, b) - distance, 0.0, hi, xtol=1e-18, rtol=1e-15)


def _ma_hori(bm: float = 0.0):
    p = ThreeInertiaParams(bm=bm)
    rig = RigConfig(model=p, drive=DriveParams(limit=10.0))
    u = 1.0  # Nm at the motor
    return rig, math.radians(p.backlash_deg), u, p.jm, p.bm, ("gear", "load")


def _modular_servo(**mods):
    p = ModularServoParams(backlash=True, **mods)
    rig = RigConfig(model=p, drive=DriveParams(limit=1.0))
    bm = p.motor_inertia_kg_m2 / p.tau_s  # the bare motor: T = J/b, k = ku/b
    ku = p.gain * bm
    u = 0.5  # normalised input
    return rig, math.radians(p.backlash_deg), u * ku, p.motor_inertia_kg_m2, bm, ("load",)


CASES = {
    "ma_hori undamped": lambda: _ma_hori(),
    "ma_hori motor damping": lambda: _ma_hori(bm=2e-3),
    "modular servo, load and damping modules": lambda: _modular_servo(
        inertia_load=True, damping_module=True
    ),
    "modular servo, backlash module only": lambda: _modular_servo(),
}


@pytest.mark.parametrize("start", ["centre", "far edge"])
@pytest.mark.parametrize("case", list(CASES))
def test_gap_closes_at_the_closed_form_time(case: str, start: str) -> None:
    rig, delta, force, j, b, others = CASES[case]()
    command = force if case.startswith("ma_hori") else 0.5
    plant = make_plant(rig, EncoderParams())
    if start == "far edge":
        plant.set_state(motor_angle_rad=-delta)  # at the -delta edge, about to cross
        distance = 2.0 * delta
    else:
        distance = delta  # reset: centred in the gap
    theta0 = plant.motor_angle_rad
    assert plant.contact == 0
    t_star = _closing_time(distance, force, j, b)
    assert 1e-3 < t_star < 0.1  # a few periods: the step is cut in grid steps and a rest
    plant.advance(t_star * (1 - EPS), command)
    st = plant.state()
    assert st["backlash_contact"] == 0 and plant.events == 0, (case, start, t_star)
    for name in others:  # the load side has not moved
        assert st[f"{name}_angle_rad"] == 0.0 and st[f"{name}_speed_rad_s"] == 0.0
    t = plant.time_s
    assert plant.motor_angle_rad - theta0 == pytest.approx(_theta(t, force, j, b), rel=1e-12)
    assert plant.motor_speed_rad_s == pytest.approx(_omega(t, force, j, b), rel=1e-12)
    plant.advance(2 * EPS * t_star, command)
    assert plant.state()["backlash_contact"] == 1 and plant.events == 1, (case, start, t_star)


def test_the_gap_is_twice_the_half_width() -> None:
    """Crossing the whole gap from one edge takes sqrt(2) times as long as from the centre
    for the undamped motor (distance 2 delta against delta): the two runs above, compared."""
    rig, delta, force, j, b, _ = _ma_hori()
    times = []
    for x0 in (0.0, -delta):
        plant = make_plant(rig, EncoderParams())
        plant.set_state(motor_angle_rad=x0)
        dt = 1e-5
        while plant.contact == 0:
            plant.advance(dt, force)
        times.append(plant.time_s)
    # located to one 10 us step of ~1.5 ms and ~2.1 ms
    assert times[1] / times[0] == pytest.approx(math.sqrt(2), abs=2 * 1e-5 / times[0])
