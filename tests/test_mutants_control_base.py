"""Tests for mutants of hil/control/limits.py and base.py that tests/test_control_*.py let survive.

Found by `make mutation` (docs/testing.md). Expected values are the documented rules
(hil/control/limits.py's validation messages and clamp, Controller.reset's "back to rest; the
rate limit starts from u", a fault step holding the command with the drive's bit) or a fresh
controller stepped alongside.
"""

from __future__ import annotations

import math

import pytest

from hil.control.base import Controller, ControlOutput
from hil.control.integer import make_pi
from hil.control.limits import Limits
from hil.control.pidk import make_pidk

T = 1e-3


@pytest.mark.parametrize(
    "kw,message",
    [
        ({"upper": math.inf, "lower": 0.0}, "limits must be finite"),
        ({"upper": 1.0, "lower": -math.inf}, "limits must be finite"),
        ({"upper": 1.0, "lower": 1.0}, "lower (1.0) must be < upper (1.0)"),
        ({"upper": 1.0, "lower": 2.0}, "lower (2.0) must be < upper (1.0)"),
        (
            {"upper": 1.0, "lower": 0.0, "rate_per_s": 0.0},
            "rate_per_s must be > 0 or None, got 0.0",
        ),
        ({"upper": 1.0, "lower": 0.0, "anti_windup": "x"}, "anti_windup must be one of"),
        (
            {"upper": 1.0, "lower": 0.0, "tracking_gain": -1.0},
            "tracking_gain must be >= 0 or None, got -1.0",
        ),
    ],
)
def test_bad_limits_are_refused_with_the_reason(kw, message) -> None:
    with pytest.raises(ValueError) as err:
        Limits(**kw)
    assert str(err.value).startswith(message)


def test_edge_values_of_the_limits_are_accepted() -> None:
    for gain in (0.0, 0.5, 1.0, 2.0):
        assert Limits(1.0, 0.0, tracking_gain=gain).tracking_gain == gain
    assert Limits(1.0, 0.0, rate_per_s=1e-9).rate_per_s == 1e-9


def test_clamp() -> None:
    lim = Limits(2.0, -1.0)
    for u, want in ((5.0, 2.0), (2.0, 2.0), (1.5, 1.5), (0.0, 0.0), (-1.0, -1.0), (-3.0, -1.0)):
        assert lim.clamp(u) == want


def test_period_must_be_positive() -> None:
    for period in (0.0, -T):
        with pytest.raises(ValueError, match=f"period must be > 0, got {period}"):
            Controller(make_pi(1.0, 1.0, T), Limits.symmetric(1.0), period)


def test_a_fault_step_holds_the_command_with_the_drive_bit() -> None:
    c = Controller(make_pi(0.5, 20.0, T), Limits.symmetric(10.0), T)
    for _ in range(5):
        u = c.step(1.0, 0.0).u
    for bit in (True, False):
        out = c.step(math.nan, 0.0, drive_saturated=bit)
        assert out.fault is True and out.saturated is bit and out.u == u == out.u_unlimited
    kept = ControlOutput(1.5, 2.5, True, 3.5, True).copy()
    assert (kept.u, kept.u_unlimited, kept.saturated, kept.integral, kept.fault) == (
        1.5,
        2.5,
        True,
        3.5,
        True,
    )


@pytest.mark.parametrize("law", ["pi", "pidk"])
def test_reset_is_back_to_rest(law) -> None:
    def make():
        if law == "pi":
            return make_pi(0.5, 20.0, T)
        return make_pidk(0.5, 72.0, -0.003, 0.5, T, memory=50)

    lim = Limits.symmetric(3.0)
    c = Controller(make(), lim, T)
    for n in range(30):
        out = c.step(10.0, 0.1 * n)
    assert out.saturated and out.integral != 0.0
    c.reset()
    assert c.command == 0.0
    assert (out.u, out.u_unlimited, out.saturated, out.fault, out.integral) == (
        0.0,
        0.0,
        False,
        False,
        0.0,
    )
    c.reset(5.0)  # clamped to the limits
    assert c.command == 3.0 and out.u == out.u_unlimited == 3.0
    c.reset(1.25)
    assert c.command == 1.25
    # after a reset the controller steps as a fresh one (states and history cleared)
    c.reset()
    fresh = Controller(make(), lim, T)
    for n in range(10):
        a, b = c.step(1.0, 0.01 * n), fresh.step(1.0, 0.01 * n)
        assert (a.u, a.u_unlimited, a.integral) == (b.u, b.u_unlimited, b.integral)


def test_switch_with_new_limits_uses_them() -> None:
    c = Controller(make_pi(0.5, 20.0, T), Limits.symmetric(10.0), T)
    for _ in range(5):
        c.step(1.0, 0.0)
    new = Limits.symmetric(0.1)
    c.switch(make_pi(0.5, 20.0, T), new)
    assert c.limits is new
    out = c.step(100.0, 0.0)
    assert out.u == 0.1 and out.saturated
