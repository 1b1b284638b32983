"""DC motor, modular-servo variants, drive (saturation, lag, ZOH) and Coulomb friction,
each against its closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.encoder import EncoderParams
from plant_emulator.models import make_plant
from plant_emulator.params import (
    DcMotorParams,
    DriveParams,
    ModularServoParams,
    RigConfig,
    ThreeInertiaParams,
)

K, T = 194.0, 0.06025  # Dulf et al.
# The flows are exact: the only error is rounding, ~1e-15 per step; 1e-12 relative allows
# for a few thousand steps.
REL = 1e-12


def dc_rig(**model) -> RigConfig:
    return RigConfig(model=DcMotorParams(**model), drive=DriveParams(limit=1.0))


def _run(plant, u, n, dt=1e-3):
    out = []
    for _ in range(n):
        plant.advance(dt, u)
        out.append(plant.motor_speed_rad_s)
    return np.array(out)


def test_dc_motor_step_is_k_one_minus_exp() -> None:
    plant = make_plant(dc_rig(), EncoderParams())
    t = np.arange(1, 501) * 1e-3
    got = _run(plant, 0.5, 500)
    ref = 0.5 * K * (1 - np.exp(-t / T))
    assert np.abs(got - ref).max() < REL * ref.max()
    # the angle is the integral: 0.5 k (t - T (1 - e^(-t/T)))
    theta = 0.5 * K * (t[-1] - T * (1 - math.exp(-t[-1] / T)))
    assert plant.motor_angle_rad == pytest.approx(theta, rel=REL)


def test_paper_160_rad_s_needs_about_0_82() -> None:
    plant = make_plant(dc_rig(), EncoderParams())
    _run(plant, 0.82, 2000)  # 33 time constants: at steady state to 1e-14
    assert plant.motor_speed_rad_s == pytest.approx(0.82 * K, rel=REL)
    assert 159 < plant.motor_speed_rad_s < 160


def test_volts_input_scales_and_the_limit_is_in_volts() -> None:
    rig = RigConfig(
        model=DcMotorParams(input_unit="volts", volts_per_unit=12.0), drive=DriveParams(limit=12)
    )
    plant = make_plant(rig, EncoderParams())
    _run(plant, 6.0, 300)
    ref = make_plant(dc_rig(), EncoderParams())
    _run(ref, 0.5, 300)
    assert plant.motor_speed_rad_s == pytest.approx(ref.motor_speed_rad_s, rel=REL)
    assert plant.state()["applied_input"] == 6.0 and not plant.drive_saturated
    plant.advance(1e-3, 30.0)
    assert plant.drive_saturated and plant.state()["applied_input"] == 12.0


def test_drive_saturates_and_reports_it() -> None:
    plant = make_plant(dc_rig(), EncoderParams())
    got = _run(plant, 2.5, 300)
    t = np.arange(1, 301) * 1e-3
    assert np.abs(got - K * (1 - np.exp(-t / T))).max() < REL * K  # as if u = 1
    assert plant.drive_saturated
    assert plant.state()["command"] == 2.5 and plant.state()["applied_input"] == 1.0
    plant.advance(1e-3, -0.3)
    assert not plant.drive_saturated
    plant.advance(1e-3, -1.0001)
    assert plant.drive_saturated and plant.state()["applied_input"] == -1.0


def test_drive_lag_two_time_constants() -> None:
    """k / ((T s + 1)(tau s + 1)): step response k (1 - (T e^-t/T - tau e^-t/tau)/(T - tau))."""
    tau = 0.004
    rig = RigConfig(model=DcMotorParams(), drive=DriveParams(limit=1.0, lag_s=tau))
    plant = make_plant(rig, EncoderParams())
    got = _run(plant, 1.0, 300)
    t = np.arange(1, 301) * 1e-3
    ref = K * (1 - (T * np.exp(-t / T) - tau * np.exp(-t / tau)) / (T - tau))
    assert np.abs(got - ref).max() < REL * K
    assert plant.state()["applied_input"] == pytest.approx(1 - math.exp(-0.3 / tau), rel=REL)


def test_zero_order_hold_any_dt() -> None:
    """Held input: one 7.3 ms step equals 73 steps of 0.1 ms with the same command."""
    a = make_plant(dc_rig(), EncoderParams())
    b = make_plant(dc_rig(), EncoderParams())
    a.advance(7.3e-3, 0.4)
    for _ in range(73):
        b.advance(1e-4, 0.4)
    assert a.motor_speed_rad_s == pytest.approx(b.motor_speed_rad_s, rel=REL)
    assert a.motor_angle_rad == pytest.approx(b.motor_angle_rad, rel=REL)


def test_load_torque_lowers_the_steady_speed() -> None:
    # DC motor: torques in input units, so w_ss = k (u - T_l)
    plant = make_plant(dc_rig(), EncoderParams())
    plant.set_load_torque(0.1)
    _run(plant, 0.5, 2000)
    assert plant.motor_speed_rad_s == pytest.approx(K * 0.4, rel=REL)


def test_modular_servo_rigid_modules_time_constant_and_gain() -> None:
    """Rigid modules: J = Jm + Jl, b = bm + bd: gain ku/b, time constant J/b."""
    p = ModularServoParams(damping_module=True, inertia_load=True)
    plant = make_plant(RigConfig(model=p, drive=DriveParams(limit=1.0)), EncoderParams())
    bm = p.motor_inertia_kg_m2 / p.tau_s
    ku = p.gain * bm
    j = p.motor_inertia_kg_m2 + p.load_inertia_kg_m2
    b = bm + p.damping_nm_s_rad
    t = np.arange(1, 1001) * 1e-3
    got = _run(plant, 0.5, 1000)
    ref = 0.5 * ku / b * (1 - np.exp(-t * b / j))
    assert np.abs(got - ref).max() < REL * ref.max()
    # without modules it is exactly the paper's DC motor
    bare = make_plant(
        RigConfig(model=ModularServoParams(), drive=DriveParams(limit=1.0)), EncoderParams()
    )
    ref_dc = make_plant(dc_rig(), EncoderParams())
    assert _run(bare, 0.5, 200)[-1] == pytest.approx(_run(ref_dc, 0.5, 200)[-1], rel=REL)


def test_modular_servo_backlash_load_waits_for_the_gap() -> None:
    p = ModularServoParams(backlash=True, inertia_load=True, damping_module=True)
    plant = make_plant(RigConfig(model=p, drive=DriveParams(limit=1.0)), EncoderParams())
    delta = math.radians(p.backlash_deg)
    # free motor until the gap closes: theta_m = k u (t - T (1 - e^-t/T))
    while plant.motor_angle_rad < 0.9 * delta:
        plant.advance(1e-4, 0.5)
        st = plant.state()
        assert st["load_angle_rad"] == 0.0 and st["backlash_contact"] == 0
    t = plant.time_s
    assert plant.motor_speed_rad_s == pytest.approx(0.5 * K * (1 - math.exp(-t / T)), rel=REL)
    for _ in range(4000):
        plant.advance(1e-3, 0.5)
    # at steady state everything turns together: w = ku u / (bm + bd), in contact
    bm = p.motor_inertia_kg_m2 / p.tau_s
    w_ss = 0.5 * p.gain * bm / (bm + p.damping_nm_s_rad)
    assert plant.motor_speed_rad_s == pytest.approx(w_ss, rel=1e-9)
    assert plant.state()["load_speed_rad_s"] == pytest.approx(w_ss, rel=1e-9)
    assert plant.state()["backlash_contact"] == 1


def _coulomb_rig(fc: float) -> RigConfig:
    return RigConfig(model=ModularServoParams(coulomb_nm=fc), drive=DriveParams(limit=1.0))


def test_coulomb_friction_holds_below_breakaway() -> None:
    p = ModularServoParams()
    ku = p.gain * p.motor_inertia_kg_m2 / p.tau_s
    fc = 0.3 * ku  # breakaway at u = 0.3
    plant = make_plant(_coulomb_rig(fc), EncoderParams())
    _run(plant, 0.29, 100)
    assert plant.motor_speed_rad_s == 0.0 and plant.motor_angle_rad == 0.0
    assert plant.state()["motor_stuck"]
    got = _run(plant, 0.5, 500)
    t = np.arange(1, 501) * 1e-3
    # J w' = ku u - b w - fc: w = (ku u - fc)/b (1 - e^-t/T)
    b = p.motor_inertia_kg_m2 / p.tau_s
    ref = (ku * 0.5 - fc) / b * (1 - np.exp(-t / p.tau_s))
    assert np.abs(got - ref).max() < REL * ref.max()


def test_coulomb_coast_down_stops_at_the_closed_form_time_and_stays() -> None:
    p = ModularServoParams()
    b = p.motor_inertia_kg_m2 / p.tau_s
    fc = 2e-3
    plant = make_plant(_coulomb_rig(fc), EncoderParams())
    plant.set_state(motor_speed_rad_s=100.0)
    # w(t) = (w0 + fc/b) e^-t/T - fc/b, zero at t* = T ln(1 + b w0 / fc)
    t_stop = p.tau_s * math.log(1 + b * 100.0 / fc)
    n_before = int(t_stop / 1e-3)
    got = _run(plant, 0.0, n_before)
    t = np.arange(1, n_before + 1) * 1e-3
    ref = (100.0 + fc / b) * np.exp(-t / p.tau_s) - fc / b
    assert np.abs(got - ref).max() < 1e-10 * 100
    theta_stop = p.tau_s * (100.0 + fc / b) * (1 - math.exp(-t_stop / p.tau_s)) - fc / b * t_stop
    _run(plant, 0.0, 200)
    assert plant.motor_speed_rad_s == 0.0 and plant.state()["motor_stuck"]
    assert plant.motor_angle_rad == pytest.approx(theta_stop, rel=1e-10)


def test_three_inertia_coulomb_and_damping_run() -> None:
    """Friction and damping together with backlash: the motor sticks once the drive stops
    and the energy has drained (no chattering loop, finitely many switches)."""
    rig = RigConfig(model=ThreeInertiaParams(coulomb_nm=0.05, bm=1e-3, bg=1e-3, bl=1e-3, cg=0.05))
    plant = make_plant(rig, EncoderParams())
    for k in range(300):
        plant.advance(1e-3, 2.0 * math.sin(2 * math.pi * 10 * k * 1e-3))
    for _ in range(3000):
        plant.advance(1e-3, 0.0)
    assert plant.state()["motor_stuck"] and plant.motor_speed_rad_s == 0.0
    assert plant.events > 10
