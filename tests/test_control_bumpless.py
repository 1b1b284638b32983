"""Bumpless switching to laws with a derivative term: the first output continues the command.

``Controller.switch`` initialises the new law from the last command u and the last
(r, y): its operators get a constant history (D of that history is Kd * x * (primed gain),
not zero for a short-memory D^k: sum_{j<=L} c_j = Gamma(L+1-k)/(Gamma(1-k) Gamma(L+1))),
and the integral takes the rest, I = u - P - D. So, for the new law's first step:

- at the same (r, y): u_1 = u + Ki T e (the step's own integral increment);
- at a moved measurement y' (r fixed): P and D^k change by the new sample only
  (the GL weight c_0 = 1), u_1 = u - (Kp + Kd T^-k) (y' - y) + Ki T (r - y').

Both hold for set-point-I (P, D on -y) and error weighting (P, D on e = r - y) alike.
Expected values are written from these formulas, not read from the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import binom, gammaln

from hil.config import parse_config
from hil.control.base import Controller
from hil.control.fopi import make_fopi
from hil.control.integer import make_pid
from hil.control.limits import Limits
from hil.control.pidk import make_pidk
from hil.daemon.controller_builder import build_controller, switch_controller

T = 1e-3
J_RIGID = 0.007  # Ma & Hori's Jm + Jg + Jl as one rigid body (kg m^2)
KP, KI, KD = 0.5, 72.178, -0.00278  # ma_hori_stable.yaml
R = 50.0


def _primed_sum(k: float, memory: int) -> float:
    """sum_{j=0}^{L} (-1)^j binom(k, j) = Gamma(L+1-k) / (Gamma(1-k) Gamma(L+1)), k < 1."""
    return math.exp(gammaln(memory + 1 - k) - gammaln(1 - k) - gammaln(memory + 1))


def _running(old_law) -> tuple[Controller, float, float]:
    """The old law on a rigid body for 80 ms, still rising (the measurement moves every
    step); returns the controller, the last measurement it saw, and the next one."""
    ctrl = Controller(old_law, Limits.symmetric(1e3), T)  # not clamped: the law's own output
    y, y_seen = 0.0, 0.0
    for _ in range(80):
        u = ctrl.step(R, y).u
        y_seen, y = y, y + T * u / J_RIGID
    assert abs(y - y_seen) > 1e-3  # still accelerating: the measurement moves
    return ctrl, y_seen, y


NEW_LAWS = {
    "pidk k=0.5 L=100": (lambda: make_pidk(KP, KI, KD, 0.5, T, memory=100), 0.5, 100),
    "pidk k=0.8 L=20": (lambda: make_pidk(1.2, 40.0, -0.01, 0.8, T, memory=20), 0.8, 20),
    "pidk constant_cost k=0.5 L=2000": (
        lambda: make_pidk(KP, KI, KD, 0.5, T, memory=2000, realisation="constant_cost"),
        0.5,
        2000,
    ),
    "pid set-point-I": (lambda: make_pid(KP, KI, KD, T), 1.0, 1),
    "pid error": (lambda: make_pid(KP, KI, KD, T, setpoint_weighting="error"), 1.0, 1),
}
GAINS = {
    "pidk k=0.8 L=20": (1.2, 40.0, -0.01),
}
OLD_LAWS = {
    "fopi": lambda: make_fopi(0.02, 0.5, 0.95, T),
    "pidk": lambda: make_pidk(KP, 30.0, 0.0, 0.5, T, memory=100),
}


def _close(got: float, want: float, scale: float, atol: float = 0.0) -> bool:
    return math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-12 * max(1.0, abs(scale)) + atol)


# The constant-cost tail is a sum of ~30 exponential states with large fitted weights that
# cancel: after prime(1) the terms add up to 1.4e7 in magnitude for a result of 0.4, so
# its D of a history at |x| ~ 50 carries ~ |Kd| 50 * 1.4e7 * 1e-16 = 2e-10 of rounding.
CC_ATOL = 1e-9


@pytest.mark.parametrize("old", list(OLD_LAWS))
@pytest.mark.parametrize("new", list(NEW_LAWS))
def test_switch_to_a_law_with_d_continues_the_command(old: str, new: str) -> None:
    make, k, memory = NEW_LAWS[new]
    kp, ki, kd = GAINS.get(new, (KP, KI, KD))
    for moved in (False, True):
        ctrl, y_last, y_next = _running(OLD_LAWS[old]())
        u_old = ctrl.command
        ctrl.switch(make())
        y1 = y_next if moved else y_last
        u1 = ctrl.step(R, y1).u
        want = u_old - (kp + kd * T ** (-k)) * (y1 - y_last) + ki * T * (R - y1)
        atol = CC_ATOL if "constant_cost" in new else 0.0
        assert _close(u1, want, u_old, atol), (old, new, moved, u1, want)
    # what the D term of the constant history is (set-point-I: x = -y; error: x = e):
    # a sign slip in I = u - P - D would move u1 by 2 |D|
    x = (R - y_last) if "error" in new else -y_last
    d_hist = kd * x * T ** (-k) * (_primed_sum(k, memory) if k < 1 else 0.0)
    if k < 1:
        assert abs(d_hist) > 1e-3, d_hist


def test_the_constant_history_d_term_is_not_zero_for_d_k() -> None:
    """The check above is sharp only where D of a constant history is not 0: the short
    memory keeps T^-k sum c_j of it (Ma & Hori eq. 16), 1.78 per rad/s at k = 0.5, L = 100."""
    s = T**-0.5 * _primed_sum(0.5, 100)
    j = np.arange(101)
    assert math.isclose(s, T**-0.5 * float(np.sum((-1.0) ** j * binom(0.5, j))), rel_tol=1e-10)
    assert 1.7 < s < 1.9


@pytest.mark.parametrize(
    "new",
    [
        {"type": "pidk", "kp": KP, "ki": KI, "kd": KD, "k": 0.5, "memory_length": 100},
        {"type": "pidk", "kp": 0.8, "ki": 50.0, "kd": 0.004, "k": 0.3, "memory_length": 300},
        {"type": "pid", "kp": KP, "ki": KI, "kd": KD},
        {"type": "pid", "kp": 0.8, "ki": 50.0, "kd": 0.004, "setpoint_weighting": "error"},
    ],
    ids=["pidk cdm", "pidk kd>0", "pid", "pid error"],
)
def test_switch_controller_from_config_to_a_law_with_d(new: dict) -> None:
    """The daemon's path (hil.daemon.controller_builder.switch_controller), from the
    embedded default's PID^k running on the rigid body to a law with Kd != 0."""
    base = {
        "timing": {"cycle_mode": "synchronous"},
        "limits": {"output_max": 1e3},
        "controller": {"type": "pidk", "kp": KP, "ki": KI, "kd": 0.0, "k": 0.5},
    }
    ctrl = build_controller(parse_config(base))
    y, y_last = 0.0, 0.0
    for _ in range(80):
        u = ctrl.step(R, y).u
        y_last, y = y, y + T * u / J_RIGID
    u_old = ctrl.command
    switch_controller(ctrl, parse_config({**base, "controller": new}).controller)
    k = new.get("k", 1.0)
    u1 = ctrl.step(R, y).u
    want = u_old - (new["kp"] + new["kd"] * T ** (-k)) * (y - y_last) + new["ki"] * T * (R - y)
    assert abs(y - y_last) > 1e-3
    assert _close(u1, want, u_old), (u1, want)
