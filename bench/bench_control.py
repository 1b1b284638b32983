"""Per-step cost of the control core, and the constant-cost operator's error.

1. D^k (k = 0.5) and the whole PID^k step, direct GL form at L/T = 5 .. 100 000, against a
   plain-Python loop over the same coefficients (the baseline); and the constant-cost form
   at the same L/T against the direct form.
2. The constant-cost error max|y - y_ref| / max|y_ref| against GL with the same memory, on a
   step, a chirp 0.1-100 rad/s and a quantised speed record from the emulator, for orders
   0.2, 0.5, 0.8 and -0.95, with the number of exponentials it took.

The signals are also used by tests/test_control_fractional.py.
"""

from __future__ import annotations

import json

import numpy as np
from scipy.signal import fftconvolve

from bench.harness import RESULTS_DIR, Comparison, compare, report
from hil.control.base import Controller
from hil.control.fractional import ConstantCostOperator, GLOperator, gl_coefficients
from hil.control.limits import Limits
from hil.control.pidk import make_pidk

T = 1e-3


def step_signal(n: int) -> np.ndarray:
    return np.ones(n)


def chirp_signal(n: int, w0: float = 0.1, w1: float = 100.0, period: float = T) -> np.ndarray:
    """Linear chirp, instantaneous frequency w0 -> w1 rad/s over n samples."""
    t = np.arange(n) * period
    dur = t[-1]
    return np.sin(w0 * t + (w1 - w0) / (2 * dur) * t**2)


def emulator_speed_record(n: int, period: float = T) -> np.ndarray:
    """Speed from encoder count differences (8000 counts/rev, 1 ms) of the emulated rig.

    The three-inertia rig with backlash (Ma & Hori Table 1, plant_emulator.models) under
    the set-point-I PID^0.5 (CDM gains, L/T = 100, 3.84 Nm limit), setpoint alternating
    50 and -20 rad/s every 3 s: quantised to 0.785 rad/s steps, as the daemon sees it.
    """
    from drivers.encoder import EncoderParams
    from plant_emulator.models import make_plant
    from plant_emulator.params import RigConfig, ThreeInertiaParams

    enc = EncoderParams(pulses_per_rev=8000, quadrature=1)
    plant = make_plant(RigConfig(model=ThreeInertiaParams()), enc)
    ctrl = Controller(
        make_pidk(0.9754, 72.178, -0.00278, 0.5, period, memory=100), Limits.symmetric(3.84), period
    )
    scale = enc.rad_per_count / period
    w = np.empty(n)
    prev = plant.encoder_count()
    for i in range(n):
        r = 50.0 if (i // 3000) % 2 == 0 else -20.0
        cnt = plant.encoder_count()
        w[i] = (cnt - prev) * scale
        prev = cnt
        plant.advance(period, ctrl.step(r, w[i]).u)
    return w


def gl_reference(a: float, memory: int | None, x: np.ndarray, period: float = T) -> np.ndarray:
    """Direct GL with memory L by FFT convolution (an independent evaluation of the sum)."""
    n = x.size
    m = n - 1 if memory is None else min(memory, n - 1)
    c = gl_coefficients(a, m) * period ** (-a)
    return fftconvolve(x, c)[:n]


def cc_error(op: ConstantCostOperator, x: np.ndarray) -> float:
    """max|y - y_ref| / max|y_ref| of the constant-cost operator against GL, same memory."""
    op.reset()
    step = op.step
    y = np.fromiter((step(v) for v in x.tolist()), float, x.size)
    ref = gl_reference(op.a, op.memory, x, op.period)
    return float(np.max(np.abs(y - ref)) / np.max(np.abs(ref)))


def _plain_python_gl(a: float, memory: int):
    """The baseline: a Python list ring buffer and a Python loop over the coefficients."""
    c = (gl_coefficients(a, memory) * T ** (-a)).tolist()
    m1 = memory + 1
    buf = [0.0] * m1
    state = [0]

    def step(x: float) -> float:
        p = state[0] - 1
        if p < 0:
            p = m1 - 1
        state[0] = p
        buf[p] = x
        acc = 0.0
        j = 0
        for i in range(p, m1):
            acc += c[j] * buf[i]
            j += 1
        for i in range(p):
            acc += c[j] * buf[i]
            j += 1
        return acc

    return step


def _calls(memory: int) -> tuple[int, int]:
    """(calls per round, rounds) so that each comparison takes a few seconds at most."""
    if memory >= 100_000:
        return 40, 5
    if memory >= 10_000:
        return 300, 5
    return 2000, 5


def _signal_source():
    rng = np.random.default_rng(1)
    vals = (50.0 + rng.normal(0, 1, 4096)).tolist()
    state = [0]

    def nxt() -> float:
        i = state[0] = (state[0] + 1) & 4095
        return vals[i]

    return nxt


def main() -> None:
    k = 0.5
    comps: list[Comparison] = []
    src = _signal_source()
    memories = (5, 100, 1000, 10_000, 100_000)
    for L in memories:
        calls, rounds = _calls(L)
        gl = GLOperator(k, T, L)
        base = _plain_python_gl(k, L)
        c = compare(
            f"D^{k} GL direct L/T={L}",
            lambda gl=gl: gl.step(src()),
            "plain-Python loop, same coefficients",
            lambda base=base: base(src()),
            calls_per_round=calls,
            rounds=rounds,
            warmup=20,
        )
        comps.append(c)
    for L in memories:
        gl = GLOperator(k, T, L)
        cc = ConstantCostOperator(k, T, L)
        calls = 2000 if L < 10_000 else 1000
        c = compare(
            f"D^{k} constant-cost L/T={L}",
            lambda cc=cc: cc.step(src()),
            f"D^{k} GL direct L/T={L}",
            lambda gl=gl: gl.step(src()),
            calls_per_round=calls,
            rounds=5,
            warmup=20,
        )
        c.extra["exponentials"] = cc.n_exponentials
        c.extra["exact_terms"] = cc.exact_terms
        c.extra["weight_fit_rel_error"] = f"{cc.fit_error:.2e}"
        comps.append(c)
    # the whole controller step (PID^k law + limits + output object)
    for L, real in (
        (100, "short_memory_gl"),
        (10_000, "short_memory_gl"),
        (10_000, "constant_cost"),
    ):
        ctrl = Controller(
            make_pidk(0.9754, 72.178, -0.00278, k, T, memory=L, realisation=real),
            Limits.symmetric(3.84),
            T,
        )
        base = _plain_python_gl(k, L)
        c = compare(
            f"PID^{k} Controller.step {real} L/T={L}",
            lambda ctrl=ctrl: ctrl.step(50.0, src()),
            f"plain-Python D^{k} loop L/T={L}",
            lambda base=base: base(src()),
            calls_per_round=_calls(L)[0],
            rounds=5,
            warmup=20,
        )
        comps.append(c)
    report("control", comps)

    # constant-cost error against GL with the same memory
    n = 60_000
    signals = {
        "step": step_signal(n),
        "chirp 0.1-100 rad/s": chirp_signal(n),
        "emulator speed (8000 c/rev)": emulator_speed_record(n),
    }
    rows = []
    for a in (0.2, 0.5, 0.8, -0.95):
        for L in (1000, 10_000, None):
            op = ConstantCostOperator(a, T, L)
            errs = {name: cc_error(op, x) for name, x in signals.items()}
            rows.append((a, L, op.n_exponentials, errs))
    print(f"\nconstant-cost error max|y - y_gl| / max|y_gl| over {n} samples (T = 1 ms):")
    names = list(signals)
    print(f"{'order':>6} {'L/T':>8} {'M':>3}  " + "  ".join(f"{s:>28}" for s in names))
    for a, L, m, errs in rows:
        print(f"{a:>6} {str(L):>8} {m:>3}  " + "  ".join(f"{errs[s]:>28.2e}" for s in names))
    worst = max(max(e.values()) for *_, e in rows)
    print(f"worst: {worst:.2e} (target <= 1e-4)")
    RESULTS_DIR.mkdir(exist_ok=True)
    with open(RESULTS_DIR / "control_cc_error.jsonl", "a", encoding="utf-8") as fh:
        for a, L, m, errs in rows:
            fh.write(
                json.dumps({"order": a, "memory": L, "exponentials": m, "errors": errs}) + "\n"
            )


if __name__ == "__main__":
    main()
