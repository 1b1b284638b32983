"""Encoder maths: counter unwrapping across wrap-around, speed from rig-time differences."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.encoder import CountUnwrapper, EncoderParams, SpeedEstimator, to_counter


@pytest.mark.parametrize("bits", [8, 16, 32])
def test_to_counter_is_twos_complement(bits: int) -> None:
    half = 1 << (bits - 1)
    assert to_counter(half - 1, bits) == half - 1
    assert to_counter(half, bits) == -half
    assert to_counter(-half - 1, bits) == half - 1
    assert to_counter(-1, bits) == -1


@settings(max_examples=200, deadline=None)
@given(
    bits=st.sampled_from([8, 12, 16, 32]),
    start=st.integers(-(2**40), 2**40),
    steps=st.lists(st.integers(-100, 100), min_size=1, max_size=300),
)
def test_unwrap_recovers_the_true_count(bits: int, start: int, steps: list[int]) -> None:
    limit = (1 << (bits - 1)) - 1
    steps = [max(-limit, min(limit, s * (1 << max(bits - 8, 0)) // 2)) for s in steps]
    u = CountUnwrapper(bits)
    true = start
    first = u.update(to_counter(true, bits))
    offset = true - first
    for s in steps:
        true += s
        assert u.update(to_counter(true, bits)) + offset == true


def test_unwrap_through_the_32_bit_boundary_counts_wraps() -> None:
    u = CountUnwrapper(32)
    top = 2**31 - 3
    seen = [u.update(to_counter(top + i, 32)) for i in range(6)]
    assert seen == [top + i for i in range(6)]
    assert u.wraps == 1


def test_speed_at_constant_rate_is_exact_on_counts() -> None:
    enc = EncoderParams(pulses_per_rev=2000, quadrature=4)  # 8000 counts/rev
    est = SpeedEstimator(enc)
    w = 50.0  # rad/s
    t_us = 0
    for k in range(200):
        t_us = (k * 1000) % 65536  # 1 ms samples, rig clock wraps every 65.536 ms
        count = math.floor(w * k * 1e-3 / enc.rad_per_count)
        v = est.update(count, t_us)
    # floor quantisation: each 1 ms estimate is within one count per interval of the truth
    assert abs(v - w) <= enc.rad_per_count / 1e-3 + 1e-9
    assert est.ready


def test_speed_sign_and_gear_follow_the_config() -> None:
    enc = EncoderParams(pulses_per_rev=1000, sign=-1, gear_ratio=2.0)
    est = SpeedEstimator(enc)
    est.update(0, 0)
    v = est.update(-10, 1000)  # counts fall with sign -1 when the motor turns forward
    assert v == pytest.approx(10 * 2.0 * 2 * math.pi / 1000 / 1e-3)


def test_long_gap_uses_the_expected_interval_to_count_rig_clock_wraps() -> None:
    enc = EncoderParams()
    est = SpeedEstimator(enc)
    est.update(0, 60000)
    gap_s = 0.2  # three whole wraps of the 16-bit microsecond clock plus a remainder
    t_us = (60000 + round(gap_s * 1e6)) % 65536
    v = est.update(8000, t_us, expected_dt_s=gap_s)
    assert v == pytest.approx(2 * math.pi / gap_s)
    est2 = SpeedEstimator(enc)
    est2.update(0, 60000)
    assert est2.update(8000, t_us) != pytest.approx(2 * math.pi / gap_s)  # without: ambiguous


def test_repeated_sample_keeps_the_estimate() -> None:
    est = SpeedEstimator(EncoderParams())
    est.update(0, 0)
    v = est.update(8, 1000)
    assert est.update(8, 1000) == v and est.zero_intervals == 1


def test_filter_is_a_first_order_lag() -> None:
    tau = 0.01
    enc = EncoderParams(speed_filter_s=tau)
    est = SpeedEstimator(enc)
    for k in range(5):  # at rest
        est.update(0, k * 1000)
    step_counts = 8  # per 1 ms
    count = 0
    for k in range(5, 15):
        count += step_counts
        v = est.update(count, k * 1000)
    raw = step_counts * enc.rad_per_count / 1e-3
    assert v / raw == pytest.approx(1 - math.exp(-10 * 1e-3 / tau), rel=1e-9)
