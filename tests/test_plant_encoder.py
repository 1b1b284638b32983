"""Encoder model (floor, sign, gear ratio, quadrature, wrap-around, noise) and the plant API."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.encoder import EncoderParams
from plant_emulator.models import make_plant
from plant_emulator.params import DcMotorParams, DriveParams, RigConfig, ThreeInertiaParams

DC = RigConfig(model=DcMotorParams(), drive=DriveParams(limit=1.0))


def _at_counts(enc: EncoderParams, counts: float, rig: RigConfig = DC) -> int:
    """The raw count with the motor at ``counts`` nominal counts of angle."""
    plant = make_plant(rig, enc)
    plant.set_state(motor_angle_rad=counts * enc.rad_per_count * enc.gear_ratio)
    return plant.encoder_count()


def test_floor_quantisation_both_signs() -> None:
    enc = EncoderParams()
    assert _at_counts(enc, 10.5) == 10
    assert _at_counts(enc, 0.25) == 0
    assert _at_counts(enc, -0.25) == -1  # floor, not truncation towards zero
    assert _at_counts(enc, -10.5) == -11
    # 8000 pulse/rev without quadrature is 8000 counts per revolution
    plant = make_plant(DC, enc)
    plant.set_state(motor_angle_rad=2 * math.pi * 1.0000001)
    assert plant.encoder_count() == 8000


def test_quadrature_and_gear_ratio() -> None:
    x4 = EncoderParams(quadrature=4)
    plant = make_plant(DC, x4)
    plant.set_state(motor_angle_rad=2 * math.pi * 1.0000001)
    assert plant.encoder_count() == 32000
    geared = EncoderParams(gear_ratio=2.0)
    plant = make_plant(DC, geared)
    plant.set_state(motor_angle_rad=2 * math.pi * 2.0000001)  # two motor turns
    assert plant.encoder_count() == 8000  # one measured-shaft turn


@pytest.mark.parametrize("bits", [8, 16, 32])
def test_wrap_around_at_the_counter_limit_both_directions(bits: int) -> None:
    enc = EncoderParams(counter_bits=bits)
    top = 2 ** (bits - 1)
    assert _at_counts(enc, top - 0.5) == top - 1
    assert _at_counts(enc, top + 0.5) == -top  # wraps to the most negative value
    assert _at_counts(enc, -top + 0.5) == -top
    assert _at_counts(enc, -top - 0.5) == top - 1  # and back from below
    assert _at_counts(enc, 2 * top + 3.5) == 3  # a full counter turn later


def test_moving_wrap_unwraps_to_the_true_angle() -> None:
    """8-bit counter on a motor reaching 78 rad/s (99 counts/ms, under the 128 an 8-bit
    difference can carry): differences modulo 2^8 add up to the floor of the true angle."""
    enc = EncoderParams(counter_bits=8)
    plant = make_plant(DC, enc)
    prev = plant.encoder_count()
    total = 0
    wrapped = 0
    for _ in range(300):
        plant.advance(1e-3, 0.4)
        c = plant.encoder_count()
        assert -128 <= c <= 127
        step = (c - prev + 128) % 256 - 128
        wrapped += step != c - prev
        total += step
        prev = c
    assert wrapped > 50
    assert total == math.floor(plant.motor_angle_rad / enc.rad_per_count)


def test_sign_convention_end_to_end() -> None:
    """Positive input -> increasing counts by default; sign -1 reverses the counts only."""
    for rig in (DC, RigConfig(model=ThreeInertiaParams())):
        for sign in (1, -1):
            plant = make_plant(rig, EncoderParams(sign=sign))
            counts = [plant.encoder_count()]
            for _ in range(50):
                plant.advance(1e-3, 1.0)
                counts.append(plant.encoder_count())
            assert plant.motor_speed_rad_s > 0 and plant.motor_angle_rad > 0
            # three-inertia: 0.18 rad (229 counts) after 50 ms at 1 Nm, 143 rad/s^2
            assert sign * (counts[-1] - counts[0]) > 200
            if rig is DC:  # first order: never runs backwards
                assert (sign * np.diff(counts) >= 0).all()


def test_count_noise_is_seeded_and_of_the_stated_size() -> None:
    enc = EncoderParams(noise_counts=2.0)
    a = make_plant(DC, enc, seed=7)
    b = make_plant(DC, enc, seed=7)
    c = make_plant(DC, enc, seed=8)
    sa = [a.encoder_count() for _ in range(4000)]
    assert sa == [b.encoder_count() for _ in range(4000)]
    assert sa != [c.encoder_count() for _ in range(4000)]
    # floor(N(0, 2)) has mean -0.5 and std sqrt(4 + 1/12); 4000 samples: std error of the
    # mean 0.03, of the std ~0.02 -> 0.15 tolerances are 5 sigma
    assert np.mean(sa) == pytest.approx(-0.5, abs=0.15)
    assert np.std(sa) == pytest.approx(math.sqrt(4 + 1 / 12), abs=0.15)
    a.reset()
    assert [a.encoder_count() for _ in range(100)] == sa[:100]


def test_state_has_every_angle_speed_contact_input_and_time() -> None:
    plant = make_plant(RigConfig(), EncoderParams())
    plant.advance(1e-3, 5.0)
    st = plant.state()
    for body in ("motor", "gear", "load"):
        assert f"{body}_angle_rad" in st and f"{body}_speed_rad_s" in st
    assert st["backlash_contact"] in (-1, 0, 1)
    assert st["applied_input"] == 3.84 and st["command"] == 5.0  # Ma & Hori drive limit
    assert st["drive_saturated"] is True and plant.drive_saturated
    assert st["time_s"] == pytest.approx(1e-3)
    assert st["motor_speed_rad_s"] == plant.motor_speed_rad_s
    assert st["motor_angle_rad"] == plant.motor_angle_rad


def test_reset_and_bad_dt() -> None:
    plant = make_plant(RigConfig(), EncoderParams())
    for _ in range(20):
        plant.advance(1e-3, 1.0)
    plant.set_load_torque(0.2)
    plant.reset()
    st = plant.state()
    assert st["time_s"] == 0.0 and st["motor_speed_rad_s"] == 0.0 and st["load_torque_nm"] == 0
    assert plant.encoder_count() == 0
    with pytest.raises(ValueError):
        plant.advance(0.0, 1.0)
    with pytest.raises(ValueError):
        plant.advance(-1e-3, 1.0)
    with pytest.raises(ValueError):
        plant.advance(1e-3, float("nan"))
    assert plant.time_s == 0.0


def test_counts_fit_i32_at_the_default_width() -> None:
    enc = EncoderParams()
    assert _at_counts(enc, 2**31 + 5.5) == -(2**31) + 5
    assert -(2**31) <= _at_counts(enc, 3.7e9) < 2**31
