"""The linear three-inertia model (no backlash gap) against corrected eq. (13) of Ma & Hori.

Eq. (13) is typed here from docs/papers.md (with the corrected s^2 coefficient of the
denominator), independently of the plant code; the plant's state-space model, its
integrator and `hil model info` are compared against it.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.signal

from drivers.encoder import EncoderParams
from hil.cli import main
from hil.config import CONFIG_DIR
from plant_emulator.models import chain_from_params, linear_model, make_plant
from plant_emulator.params import DcMotorParams, DriveParams, RigConfig, ThreeInertiaParams

JM, JG, JL, KG, KS = 0.0007, 0.0034, 0.0029, 3000.0, 198.49  # Table 1


def eq13() -> tuple[np.ndarray, np.ndarray]:
    """omega_m / T_m = (q4 s^4 + q2 s^2 + q0) / (s (p4 s^4 + p2 s^2 + p0)), corrected p2."""
    q = [JG * JL, 0.0, (KS + KG) * JL + KS * JG, 0.0, KG * KS]
    p = [
        JM * JG * JL,
        0.0,
        KS * JM * (JG + JL) + KG * JL * (JM + JG),
        0.0,
        (JM + JG + JL) * KS * KG,
    ]
    return np.array(q), np.polymul(p, [1.0, 0.0])


def eq13_as_printed_p2() -> float:
    """The paper's misprinted s^2 coefficient Ks Jm (Jg + Jl) + Kg (Jm Jl + Jg + Jl)."""
    return KS * JM * (JG + JL) + KG * (JM * JL + JG + JL)


def test_frequency_response_matches_eq13() -> None:
    num, den = eq13()
    a, b, c, d = linear_model(chain_from_params(ThreeInertiaParams()))
    w = np.logspace(0, 4, 2000)
    s = 1j * w
    g_paper = np.polyval(num, s) / np.polyval(den, s)
    g_plant = np.array([(c @ np.linalg.solve(si * np.eye(a.shape[0]) - a, b))[0, 0] for si in s])
    # both are exact rational functions evaluated in double precision; close to the
    # undamped poles and zeros the relative condition grows (1/distance), 1e-8 covers it
    rel = np.abs(g_plant - g_paper) / np.abs(g_paper)
    assert rel.max() < 1e-8, rel.max()


def test_the_misprinted_coefficient_is_not_the_model() -> None:
    a, b, c, d = linear_model(chain_from_params(ThreeInertiaParams()))
    _, den = scipy.signal.ss2tf(a, b, c, d)
    den = den / den[0]
    p2 = KS * JM * (JG + JL) + KG * JL * (JM + JG)
    assert den[2] == pytest.approx(p2 / (JM * JG * JL), rel=1e-10)
    assert abs(eq13_as_printed_p2() - p2) / p2 > 1.0  # the typo is off by > 100 %


def test_step_response_matches_scipy_signal() -> None:
    """The exact-flow integrator, no backlash, 1 Nm step, vs scipy.signal.step of eq. (13)."""
    rig = RigConfig(model=ThreeInertiaParams(backlash_deg=0.0))
    plant = make_plant(rig, EncoderParams())
    n = 400
    got = []
    for _ in range(n):
        plant.advance(1e-3, 1.0)
        got.append(plant.motor_speed_rad_s)
    num, den = eq13()
    t = np.arange(1, n + 1) * 1e-3
    _, ref = scipy.signal.step(scipy.signal.lti(num, den), T=np.concatenate([[0.0], t]))
    # scipy's step is an expm-based ZOH solution too: both exact up to rounding (~1e-12
    # of the 57 rad/s reached); 1e-9 relative to the peak leaves margin
    err = np.abs(np.array(got) - ref[1:]).max()
    assert err < 1e-9 * np.abs(ref).max(), err
    # and it is not trivially zero: a rigid body 1/(J s) would be off by the vibration
    rigid = t / (JM + JG + JL)
    assert np.abs(np.array(got) - rigid).max() > 1e-3


def test_step_with_backlash_in_contact_matches_linear_after_closing() -> None:
    """With the gap, the motor runs free (1/(Jm s)) until the gap closes at d = delta."""
    plant = make_plant(RigConfig(drive=DriveParams(limit=10.0)), EncoderParams())
    delta = math.radians(0.5)
    # free motor: theta = u t^2 / (2 Jm) reaches delta at t* = sqrt(2 Jm delta / u)
    u = 1.0
    t_star = math.sqrt(2 * JM * delta / u)
    dt = t_star / 10
    for _ in range(9):
        plant.advance(dt, u)
        st = plant.state()
        assert st["gear_angle_rad"] == 0.0 and st["load_angle_rad"] == 0.0
        assert st["backlash_contact"] == 0
        # a recurring step length is integrated from a cached block to 1/16e9 of a grid
        # step (3.2e-14 s, carried over): u/Jm * 3.2e-14 = 4.6e-11 rad/s at most
        assert st["motor_speed_rad_s"] == pytest.approx(u * st["time_s"] / JM, abs=1e-10)
    plant.advance(2 * dt, u)
    assert plant.state()["backlash_contact"] == 1
    assert plant.events == 1


def _closed_form_frequencies() -> tuple[list[float], list[float]]:
    p4, p2, p0 = JM * JG * JL, KS * JM * (JG + JL) + KG * JL * (JM + JG), (JM + JG + JL) * KS * KG
    q4, q2, q0 = JG * JL, (KS + KG) * JL + KS * JG, KG * KS
    res = sorted(math.sqrt(x.real) for x in np.roots([p4, p2, p0]) * -1)
    anti = sorted(math.sqrt(x.real) for x in np.roots([q4, q2, q0]) * -1)
    return res, anti


def _hil(capsys, *args: str) -> tuple[int, str, str]:
    """Run the `hil` CLI in-process (same parser and dispatch as the console script)."""
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_model_info_json_three_inertia(capsys) -> None:
    code, out, err = _hil(
        capsys, "model", "info", str(CONFIG_DIR / "ma_hori_stable.yaml"), "--json"
    )
    assert code == 0, err
    info = json.loads(out)
    res, anti = _closed_form_frequencies()
    assert info["resonances_rad_s"] == pytest.approx(res, rel=1e-9)
    assert info["antiresonances_rad_s"] == pytest.approx(anti, rel=1e-9)
    assert info["resonances_rad_s"] == sorted(info["resonances_rad_s"])
    assert info["dc_gain"] is None  # rigid-body integrator, no damping to ground
    assert info["integrator_gain"] == pytest.approx(1 / (JM + JG + JL))
    assert len(info["poles"]) == 5 and len(info["zeros"]) == 4
    # the mesh mode is the one near 2.3e3 rad/s the issue speaks of
    assert 2.2e3 < res[1] < 2.4e3


def test_model_info_dc_motor_text_and_json(capsys) -> None:
    cfg = str(CONFIG_DIR / "dulf_dc_motor.yaml")
    code, out, err = _hil(capsys, "model", "info", cfg, "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["dc_gain"] == pytest.approx(194.0, rel=1e-12)
    assert info["time_constant_s"] == pytest.approx(0.06025)
    assert info["poles"] == pytest.approx([-1 / 0.06025], rel=1e-12)
    assert info["zeros"] == [] and info["resonances_rad_s"] == []
    code, out, _ = _hil(capsys, "model", "info", cfg)
    assert code == 0 and "time constant: 0.06025 s" in out and "DC gain: 194 " in out


def test_model_info_bad_file_is_a_config_error(tmp_path, capsys) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("rig: {model: {type: three_inertia, jm: -1}}\n")
    code, _, err = _hil(capsys, "model", "info", str(p))
    assert code == 2 and "rig.model.jm" in err


def test_pulse_response_is_the_zoh_discretisation_of_eq13() -> None:
    """One 1 ms torque pulse: the plant's samples are the impulse response of eq. (13)
    discretised with a zero-order hold (scipy.signal.cont2discrete), i.e. the plant's
    discrete frequency response is the ZOH one at every frequency."""
    num, den = eq13()
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete(scipy.signal.tf2ss(num, den), 1e-3, "zoh")
    _, (ref,) = scipy.signal.dimpulse((ad, bd, cd, dd, 1e-3), n=301)
    plant = make_plant(RigConfig(model=ThreeInertiaParams(backlash_deg=0.0)), EncoderParams())
    got = [0.0]
    for k in range(300):
        plant.advance(1e-3, 1.0 if k == 0 else 0.0)
        got.append(plant.motor_speed_rad_s)
    # both exact ZOH maps (expm of different realisations): rounding only, ~1e-12 of the
    # peak; 1e-9 leaves margin
    err = np.abs(np.array(got) - ref[:, 0]).max()
    assert err < 1e-9 * np.abs(ref).max(), err


def test_model_info_includes_the_drive_lag_pole() -> None:
    from hil.commands.model import model_info

    rig_lag = chain_from_params(DcMotorParams(), DriveParams(limit=1.0, lag_s=0.002))
    info = model_info(rig_lag)
    assert sorted(info["poles"]) == pytest.approx(sorted([-1 / 0.002, -1 / 0.06025]), rel=1e-9)
    assert info["dc_gain"] == pytest.approx(194.0, rel=1e-12)
    assert info["drive_lag_s"] == 0.002
