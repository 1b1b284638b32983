"""The plant's flow matrices (plant_emulator/integrate.py): the Taylor polynomial the plant
uses equals scipy's expm (an independent Pade implementation) for every region of the
shipped rigs, and the build-time check that replaced expm (the half step squared, numpy
only) refuses a polynomial that stopped too early or was summed wrong."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from drivers.encoder import EncoderParams
from plant_emulator import integrate
from plant_emulator.integrate import _row_scale, flow_matrix, taylor_terms
from plant_emulator.models import make_plant
from plant_emulator.params import (
    DcMotorParams,
    ModularServoParams,
    RigConfig,
    ThreeInertiaParams,
)

RIGS = {
    "three_inertia": RigConfig(),
    "three_inertia friction": RigConfig(model=ThreeInertiaParams(coulomb_nm=0.05, cg=0.01)),
    "modular_servo": RigConfig(model=ModularServoParams(damping_module=True, backlash=True)),
    "dc_motor": RigConfig(model=DcMotorParams()),
}


@pytest.mark.parametrize("name", sorted(RIGS))
def test_every_region_flow_equals_scipy_expm(name: str) -> None:
    flow = make_plant(RIGS[name], EncoderParams())._flow
    for r, reg in enumerate(flow.regions):
        exact = expm(reg.m * flow.s)
        phi = flow._phi_raw[r][1]
        assert np.all(np.abs(phi - exact) <= 1e-11 * _row_scale(exact)), (name, r)


def _mesh() -> tuple[np.ndarray, float]:
    """The stiffest region of the three-inertia rig and its grid step."""
    flow = make_plant(RigConfig(), EncoderParams())._flow
    return flow.regions[0].m, flow.s


def test_the_half_step_check_passes_the_true_series() -> None:
    m, s = _mesh()
    terms = taylor_terms(m, s)
    assert np.array_equal(flow_matrix(m, s, terms), integrate.polynomial(terms, s))


def test_the_half_step_check_refuses_a_short_series() -> None:
    m, s = _mesh()
    terms = taylor_terms(m, s)
    with pytest.raises(ValueError, match="half-step"):
        flow_matrix(m, s, terms[: len(terms) // 2])


def test_the_half_step_check_refuses_a_wrong_term() -> None:
    m, s = _mesh()
    terms = list(taylor_terms(m, s))
    terms[2] = terms[2] * (1 + 1e-6)  # M^2/2! off by a part in a million
    with pytest.raises(ValueError, match="half-step"):
        flow_matrix(m, s, terms)
