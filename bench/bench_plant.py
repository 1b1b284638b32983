"""Plant models: simulated seconds per wall second at T = 1 ms, vs solve_ivp DOP853 + events.

Scenario: a 10 Hz sinusoidal drive command (3 Nm on the three-inertia rig, +-0.8 on the
modular servo) that reverses the torque 20 times a second, so the motor crosses the
backlash gap hundreds of times per second. The baseline integrates the same piecewise
linear model (matrices from the plant) with DOP853, terminal events at the dead-zone
edges, restarted per region, held input per 1 ms period.

Accuracy is stated next to speed: each run's error against DOP853 at rtol 1e-13 over the
first 150 ms (the system is chaotic: beyond ~0.3 s no two solvers agree point-wise).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
from scipy.integrate import solve_ivp

from bench.harness import compare, compare_runs, report
from drivers.encoder import EncoderParams
from plant_emulator.models import chain_from_params, linear_matrices, make_plant
from plant_emulator.params import (
    DcMotorParams,
    DriveParams,
    ModularServoParams,
    RigConfig,
    ThreeInertiaParams,
)

DT = 1e-3


def _cases() -> dict[str, tuple[RigConfig, float]]:
    return {
        "three_inertia backlash": (RigConfig(), 3.0),
        "three_inertia no backlash": (RigConfig(model=ThreeInertiaParams(backlash_deg=0.0)), 3.0),
        "dc_motor": (RigConfig(model=DcMotorParams(), drive=DriveParams(limit=1.0)), 0.8),
        "modular_servo all modules": (
            RigConfig(
                model=ModularServoParams(damping_module=True, inertia_load=True, backlash=True),
                drive=DriveParams(limit=1.0),
            ),
            0.8,
        ),
    }


def command(k: int, amp: float) -> float:
    return amp * math.sin(2 * math.pi * 10.0 * k * DT)


class Dop853Plant:
    """The baseline: the same model as an ODE, DOP853 with events at the dead-zone edges."""

    def __init__(self, rig: RigConfig, rtol: float = 1e-10) -> None:
        self.chain = chain_from_params(rig.model, rig.drive)
        self.limit = rig.drive.limit
        self.rtol = rtol
        self.atol = rtol * 1e-2
        self.mats = {c: linear_matrices(self.chain, c) for c in (-1, 0, 1)}
        self.bl = self.chain.backlash_index
        self.delta = self.chain.couplings[self.bl].backlash_rad if self.bl is not None else 0.0
        self.reset()

    def reset(self) -> None:
        nx = self.mats[1][0].shape[0]
        self.x = np.zeros(nx)
        self.side = 0 if self.bl is not None else 1
        self.t = 0.0
        self.crossings = 0

    def _defl(self, y: np.ndarray) -> float:
        return y[2 * self.bl] - y[2 * self.bl + 2]

    def _events(self):
        if self.bl is None:
            return [], []
        delta = self.delta

        def hi(t, y, *a):
            return self._defl(y) - delta

        def lo(t, y, *a):
            return self._defl(y) + delta

        hi.terminal = lo.terminal = True
        if self.side == 1:
            hi.direction = -1
            return [hi], [0]
        if self.side == -1:
            lo.direction = 1
            return [lo], [0]
        hi.direction, lo.direction = 1, -1
        return [hi, lo], [1, -1]

    def advance(self, dt: float, u: float) -> None:
        u = max(-self.limit, min(self.limit, u)) * self.chain.input_scale
        t0, t1 = self.t, self.t + dt
        while t0 < t1:
            a, b, e = self.mats[self.side]
            f = b * u + e[:, 0] * 0.0 + e[:, 1]
            evs, nxt = self._events()
            sol = solve_ivp(
                lambda t, x, a=a, f=f: a @ x + f,
                (t0, t1),
                self.x,
                method="DOP853",
                rtol=self.rtol,
                atol=self.atol,
                events=evs or None,
            )
            if sol.status == 1:
                i = next(i for i, te in enumerate(sol.t_events) if len(te))
                self.x, t0, self.side = sol.y_events[i][0].copy(), sol.t_events[i][0], nxt[i]
                self.crossings += 1
            else:
                self.x, t0 = sol.y[:, -1].copy(), t1
        self.t = t1


def _stepper(obj, amp: float):
    k = [0]

    def step() -> None:
        obj.advance(DT, command(k[0], amp))
        k[0] += 1

    return step


def _speeds(obj, amp: float, n: int, speed) -> np.ndarray:
    obj.reset()
    out = []
    for k in range(n):
        obj.advance(DT, command(k, amp))
        out.append(speed(obj))
    return np.array(out)


def _accuracy(rig: RigConfig, amp: float, n: int = 150) -> dict:
    ref = _speeds(Dop853Plant(rig, rtol=1e-13), amp, n, lambda o: o.x[1])
    plant = make_plant(rig, EncoderParams())
    got = _speeds(plant, amp, n, lambda o: o.motor_speed_rad_s)
    base = _speeds(Dop853Plant(rig, rtol=1e-10), amp, n, lambda o: o.x[1])
    scale = np.abs(ref).max()
    return {
        "plant max |speed error| vs DOP853 rtol 1e-13, 150 ms": f"{np.abs(got - ref).max():.2e} rad/s (of {scale:.3g})",
        "baseline (rtol 1e-10) max |speed error|, 150 ms": f"{np.abs(base - ref).max():.2e} rad/s",
    }


def _grazing_table() -> str:
    """Error vs grid step on gap excursions of ~100 us (tests/test_plant_backlash.py)."""
    from tests.test_plant_backlash import _grazing_start, dop853_reference, run_plant

    us = [1.0] * 20
    x0 = _grazing_start(1.0, 2e-6)
    ref, crossings = dop853_reference(us, x0=x0, max_step=5e-6)
    cells = []
    for k in (1, 4, 8, 16, 64):
        got, plant = run_plant(us, grid_points=k, x0=x0)
        err = np.abs(got[:, 1] - ref[:, 1]).max()
        cells.append(f"s={1e3 / k:.4g} us: {err:.1e} ({plant.events}/{crossings} switches)")
    return "; ".join(cells)


def _energy_drift() -> str:
    plant = make_plant(RigConfig(), EncoderParams())
    plant.set_state(motor_speed_rad_s=20.0, gear_speed_rad_s=-5.0, load_speed_rad_s=3.0)
    e0 = plant.energy_j()
    worst = 0.0
    for _ in range(10_000):
        plant.advance(DT, 0.0)
        worst = max(worst, abs(plant.energy_j() - e0) / e0)
    return f"max |dE|/E0 over 10 s = {worst:.1e} with {plant.events} gap crossings"


def _run_1s(plant, amp: float, split_s: float | None = None) -> None:
    """One simulated second; ``split_s``: each period as two advances (split_s, T - split_s),
    as the emulator does in immediate mode with a computation delay."""
    plant.reset()
    for k in range(1000):
        u = command(k, amp)
        if split_s is None:
            plant.advance(DT, u)
        else:
            plant.advance(split_s, u)
            plant.advance(DT - split_s, u)


def _split_case(rig: RigConfig, amp: float):
    """The emulator's immediate mode: 0.2 ms + 0.8 ms per cycle (cached step lengths)."""
    plant = make_plant(rig, EncoderParams())
    _run_1s(plant, amp, 0.2e-3)  # warm the caches
    walls, cpus = [], []
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        _run_1s(plant, amp, 0.2e-3)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return (
        f"best {1.0 / min(walls):.0f}x, median {1.0 / float(np.median(walls)):.0f}x, "
        f"{1.0 / min(cpus):.0f}x per CPU second ({plant.events} crossings)"
    )


def main() -> None:
    comparisons = []
    cases = _cases()
    for name, (rig, amp) in cases.items():
        plant = make_plant(rig, EncoderParams())
        base = Dop853Plant(rig)
        # warm both into the scenario, then time single 1 ms advances, alternating rounds
        c = compare(
            f"{name}: advance(1 ms)",
            _stepper(plant, amp),
            "  DOP853+events rtol 1e-10",
            _stepper(base, amp),
            calls_per_round=60,
            rounds=5,
            warmup=30,
        )
        walls, cpus = [], []
        for _ in range(5):  # whole simulated seconds: min and median of 5
            t0, c0 = time.perf_counter(), time.process_time()
            _run_1s(plant, amp)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        c.extra["crossings per simulated s"] = f"{plant.events}"
        c.extra["sim s per wall s"] = (
            f"per advance (median): plant {DT / (c.case.median_us * 1e-6):.0f}x, DOP853 "
            f"{DT / (c.baseline.median_us * 1e-6):.2f}x; whole 1 s runs: plant best "
            f"{1.0 / min(walls):.0f}x, median {1.0 / float(np.median(walls)):.0f}x, "
            f"{1.0 / min(cpus):.0f}x per CPU second"
        )
        if name.startswith("three_inertia backlash") or name.startswith("modular"):
            c.extra.update(_accuracy(rig, amp))
        comparisons.append(c)
    # one whole-run comparison for the headline model
    rig, amp = cases["three_inertia backlash"]
    plant = make_plant(rig, EncoderParams())
    base = Dop853Plant(rig)

    def run_plant_1s() -> None:
        plant.reset()
        for k in range(1000):
            plant.advance(DT, command(k, amp))

    def run_base_1s() -> None:
        base.reset()
        for k in range(1000):
            base.advance(DT, command(k, amp))

    cpu, wall = time.process_time(), time.perf_counter()
    c = compare_runs(
        "three_inertia backlash: 1 s run",
        run_plant_1s,
        "  DOP853+events 1 s run",
        run_base_1s,
        rounds=3,
    )
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    c.extra["sim s per wall s (median)"] = (
        f"plant {1e6 / c.case.median_us:.0f}x, DOP853 {1e6 / c.baseline.median_us:.2f}x"
    )
    c.extra["load average (1 min) during the run"] = (
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    c.extra["CPU share of the wall time"] = f"{cpu / wall:.0%} (the rest: other processes)"
    c.extra["1 s runs as 0.2 + 0.8 ms advances (emulator, immediate mode)"] = _split_case(rig, amp)
    c.extra["grazing convergence (speed error vs DOP853, max_step 5 us)"] = _grazing_table()
    c.extra["energy, zero input and damping"] = _energy_drift()
    comparisons.append(c)
    report("plant", comparisons)


if __name__ == "__main__":
    main()
