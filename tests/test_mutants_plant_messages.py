"""Every refusal in plant_emulator names the value it got and what is allowed (house rule).

Survivors of `make mutation` that replaced an error text with None or "XX...XX". Each test
calls the refusing code inside the test (mutmut attributes only calls made while a test
runs) and matches the whole message, written here from the rule, not copied from a run.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from drivers.encoder import EncoderParams
from plant_emulator.fixed_order import fixed, matmul
from plant_emulator.integrate import PiecewiseAffineFlow
from plant_emulator.models import Plant, chain_from_params
from plant_emulator.params import DcMotorParams, DriveParams


def _exact(text: str) -> str:
    return "^" + re.escape(text) + "$"


def _dc_plant() -> Plant:
    return Plant(chain_from_params(DcMotorParams()), DriveParams(), EncoderParams())


def test_an_unknown_rig_model_is_named() -> None:
    class Turbine:
        pass

    with pytest.raises(TypeError, match=_exact("unknown rig model Turbine")):
        chain_from_params(Turbine())


def test_advance_refuses_a_step_that_is_not_positive_and_a_command_not_finite() -> None:
    plant = _dc_plant()
    with pytest.raises(ValueError, match=_exact("dt_s must be > 0, got 0.0")):
        plant.advance(0.0, 1.0)
    with pytest.raises(ValueError, match=_exact("command must be finite, got nan")):
        plant.advance(0.001, float("nan"))
    assert plant.time_s == 0.0  # refused: nothing integrated


def test_set_state_names_the_unknown_state_and_the_known_ones() -> None:
    plant = _dc_plant()
    known = ", ".join(plant.names)
    with pytest.raises(KeyError, match=re.escape(f"unknown state 'gear_angle'; known: {known}")):
        plant.set_state(gear_angle=1.0)


@pytest.mark.parametrize(("step", "points"), [(0.0, 4), (-1e-3, 4), (1e-3, 0)])
def test_the_flow_refuses_an_empty_grid(step, points) -> None:
    with pytest.raises(ValueError, match=_exact("grid_step_s must be > 0 and grid_points >= 1")):
        PiecewiseAffineFlow([], lambda *a: 0, grid_step_s=step, grid_points=points)


def test_fixed_order_products_refuse_shapes_with_their_shapes() -> None:
    with pytest.raises(
        ValueError, match=_exact("fixed-order products need a matrix of at least 2 x 2, got (1, 3)")
    ):
        fixed(np.ones((1, 3)))
    with pytest.raises(
        ValueError, match=_exact("matmul needs (m, k) and (k, n) matrices, got (2, 3) (2, 2)")
    ):
        matmul(np.ones((2, 3)), np.ones((2, 2)))
