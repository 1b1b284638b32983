"""`hil design search` and the sampled loop's margins (hil/sweep/margins.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.cli import main
from hil.config import load_config, parse_config
from hil.sweep import base_mapping
from hil.sweep.evaluate import with_overrides
from hil.sweep.margins import (
    closed_loop_matrix,
    controller_response,
    controller_taps,
    plant_response,
    sample_plant,
)


def _dc_motor_measured_impulse(cfg, n: int) -> np.ndarray:
    """The measured speed's response to a unit command pulse u[0] = 1, from the emulator's
    own plant (exact piecewise integration), the command acting from t_n + d."""
    from plant_emulator.models import make_plant

    plant = make_plant(cfg.rig, cfg.encoder, seed=0)
    T, d = cfg.timing.period_s, cfg.command_delay_s
    theta = [plant.motor_angle_rad]
    u_prev = 0.0
    for k in range(n):
        u = 1.0 if k == 0 else 0.0
        if d > 0:
            plant.advance(d, u_prev)
        if T - d > 0:
            plant.advance(T - d, u)
        u_prev = u
        theta.append(plant.motor_angle_rad)
    return np.diff(theta) / T  # y[1..n]; y[0] = 0


def test_sampled_plant_matches_the_emulators_plant() -> None:
    cfg = load_config("dulf_dc_motor")
    from plant_emulator.models import chain_from_params, linear_model

    T = cfg.timing.period_s
    a, b, c, _ = linear_model(chain_from_params(cfg.rig.model, cfg.rig.drive))
    p = sample_plant(a, b, c, T, cfg.command_delay_s)
    y = np.r_[0.0, _dc_motor_measured_impulse(cfg, 4000)]  # tau = 60 ms: decayed by 4 s
    w = np.array([0.5, 5.0, 50.0, 500.0, 2000.0])
    fir = np.exp(-1j * np.outer(w * T, np.arange(y.size))) @ y
    np.testing.assert_allclose(plant_response(p, w), fir, rtol=1e-6)


def test_pid_taps_and_closed_loop_against_a_hand_written_loop() -> None:
    """The integer PID (k = 1) taps in closed form, and the closed-loop matrix's spectral
    radius against a direct simulation of the same linear loop."""
    cfg = load_config("ma_hori_stable")
    T = cfg.timing.period_s
    data = with_overrides(base_mapping("ma_hori_stable")[1], {"controller.k": 1.0})
    law_cfg = parse_config(data)
    from hil.daemon.controller_builder import build_law

    kp, ki, kd = law_cfg.controller.kp, law_cfg.controller.ki, law_cfg.controller.kd
    h, c = controller_taps(build_law(law_cfg.controller, T), T)
    # u = -Kp y - Kd (y - y_prev)/T - Ki T sum y  (backward-Euler integral, current y in)
    want = np.r_[-kp - kd / T - ki * T, kd / T - ki * T]
    np.testing.assert_allclose(h[:2], want, rtol=1e-12)
    assert c == pytest.approx(-ki * T, rel=1e-12)
    from plant_emulator.models import chain_from_params, linear_model

    a, b, cc, _ = linear_model(chain_from_params(cfg.rig.model, cfg.rig.drive))
    p = sample_plant(a, b, cc, T, cfg.command_delay_s)
    h5, c5 = controller_taps(build_law(cfg.controller, T), T)  # the config's PID^k, k = 0.5
    for hh, cc_ in ((h, c), (h5, c5)):
        rho = np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(p, hh, cc_))))
        assert _hand_loop_growth(p, hh, cc_, T) == pytest.approx(rho, rel=2e-3)


def _hand_loop_growth(p, h, c, T: float, n_steps: int = 3000) -> float:
    """The same linear loop stepped by hand (full sums over the measured history, no state
    matrix): its growth per step, renormalised as it goes, is the spectral radius."""
    x, delta, u_prev = np.zeros(p.phi.shape[0]), 1e-3, 0.0
    ys: list[float] = []
    log_growth, last = 0.0, None
    for n in range(n_steps):
        ys.append(delta / T)
        hist = np.array(ys[::-1])
        u = float(np.dot(h[: hist.size], hist[: h.size]) + c * hist[h.size :].sum())
        x, delta = p.phi @ x + p.g0 * u + p.g1 * u_prev, p.c_phi @ x + p.d0 * u + p.d1 * u_prev
        u_prev = u
        size = math.sqrt(np.dot(x, x) + delta**2 + u**2 + np.dot(hist, hist))
        if n == n_steps - 1001:
            last = log_growth + math.log(size)
        if size > 1e50:  # renormalise: the loop is linear
            x, delta, u_prev = x / size, delta / size, u_prev / size
            ys = [v / size for v in ys]
            log_growth += math.log(size)
    return math.exp((log_growth + math.log(size) - last) / 1000)


def test_controller_response_of_the_taps() -> None:
    h, c, T = np.array([1.0, -0.5, 0.25]), 0.1, 1e-3
    w = np.array([3.0, 300.0])
    z = np.exp(1j * w * T)
    want = h[0] + h[1] / z + h[2] / z**2 + c * z**-3 / (1 - 1 / z)
    np.testing.assert_allclose(controller_response(h, c, w, T), want, rtol=1e-12)


def _true_speed_metrics(overrides: dict, duration: float) -> tuple[float, float | None]:
    """Overshoot % and 5 % settling time of the first step, computed here from a direct run."""
    from hil.daemon.inprocess_rig import run_sim

    cfg = parse_config(
        {**with_overrides(base_mapping("ma_hori_stable")[1], overrides), "duration_s": duration}
    )
    sim = run_sim(cfg)
    t = np.frombuffer(sim.result.t_s, dtype=float)
    y = np.frombuffer(sim.true_speed, dtype=float)[: t.size]
    n = max(1, round(0.05 * y.size))
    yf = y[-n:].mean()
    over = max(0.0, (y.max() - yf) / (yf - y[0]) * 100)
    out = np.nonzero(np.abs(y - yf) > 0.05 * abs(yf - y[0]))[0]
    settle = None if out[-1] == y.size - 1 else t[out[-1] + 1] - t[0]
    return over, settle


def test_search_on_ma_hori_finds_one_at_least_as_good_as_the_config() -> None:
    """Constraints: the config's own overshoot and 5 % settling (first step, 1 s); the search
    must return a feasible candidate whose IAE is no worse than the config's."""
    from hil.sweep.search import search

    duration = 1.0
    over0, settle0 = _true_speed_metrics({}, duration)
    cons = {"overshoot_pct": over0 + 1e-9, "settling_5pct_s": settle0 + 1e-9}
    space = {"controller.kp": (0.3, 0.8), "controller.k": (0.3, 0.8)}
    cands = search(
        "ma_hori_stable", space, cons, samples=5, seed=3, top=10, duration_s=duration, workers=2
    )
    base = next(c for c in cands if c.is_base)
    assert base.feasible  # the config meets its own constraints
    best = cands[0]
    assert best.feasible and best.metrics["iae"] <= base.metrics["iae"]
    over, settle = _true_speed_metrics(best.params, duration)  # re-run here, independently
    assert over <= cons["overshoot_pct"] and settle <= cons["settling_5pct_s"]
    feas = [c.metrics["iae"] for c in cands if c.feasible]
    assert feas == sorted(feas)
    assert all(c.feasible for c in cands[: len(feas)])


def test_search_cli_bad_input_exits_2(capsys) -> None:
    assert main(["design", "search", "ma_hori_stable", "--param", "controller.kp=a:b"]) == 2
    assert "--param" in capsys.readouterr().err
    assert (
        main(
            [
                "design",
                "search",
                "ma_hori_stable",
                "--param",
                "controller.kp=0.1:1",
                "--constraint",
                "pm=3",
            ]
        )
        == 2
    )
    assert "allowed: phase_margin_deg" in capsys.readouterr().err


def test_ranking_feasible_first_by_objective_then_by_misses() -> None:
    from hil.sweep.search import Candidate, _rank, _violations

    cons = {"overshoot_pct": 10.0, "phase_margin_deg": 30.0}
    made = []
    for i, (over, pm, iae) in enumerate(
        [
            (12.0, 40.0, 1.0),
            (5.0, 45.0, 3.0),
            (15.0, 10.0, 0.5),
            (8.0, 35.0, 2.0),
            (None, 50.0, 0.1),
        ]
    ):
        c = Candidate({"i": i}, {"overshoot_pct": over, "phase_margin_deg": pm, "iae": iae})
        c.violations = _violations(c.metrics, cons)
        made.append(c)
    err = Candidate({"i": 5}, {"iae": 0.0}, error="config error")
    ranked = sorted([*made, err], key=_rank("iae"))
    assert [c.params["i"] for c in ranked] == [3, 1, 4, 0, 2, 5]
    assert made[4].violations == ["overshoot_pct = None (<= 10)"]  # a missing value misses
    assert made[2].violations[1].startswith("phase_margin_deg = 10.0 (>= 30)")
