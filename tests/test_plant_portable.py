"""The plant's numbers do not depend on the CPU's BLAS kernel or numpy's SIMD dispatch.

The undamped three-inertia rig with backlash amplifies a last-bit difference into a
different trajectory within a second, so the same run is repeated in subprocesses under
every OpenBLAS kernel this CPU can execute (``OPENBLAS_CORETYPE``), with numpy's
dispatched SIMD code switched off (``NPY_DISABLE_CPU_FEATURES``) and with glibc's
non-FMA libm (``GLIBC_TUNABLES``; ``x ** j`` is libm's pow), and the traces must be equal
bit for bit. Before plant_emulator/fixed_order.py the open-loop traces here split
into a Prescott/Sandybridge group and a Haswell/Zen group (and hil sim's true-speed
overshoots read [9.64, 7.94, 8.74] %, [9.6, 9.25, 11.3] % and [9.59, 7.91, 9.29] %).

The products themselves are checked against a pure-Python sum in the same order, and the
import-time probe that picks numpy's loop must reject other orders and FMA.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from fractions import Fraction
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from plant_emulator import fixed_order as fo

ROOT = Path(__file__).resolve().parent.parent

#: OpenBLAS kernel -> the /proc/cpuinfo flags it executes (Zen runs the Haswell kernel)
CORETYPES = {
    "Prescott": {"sse2", "pni"},
    "Sandybridge": {"avx"},
    "Haswell": {"avx2", "fma"},
    "Zen": {"avx2", "fma"},
    "SkylakeX": {"avx512f", "avx512dq", "avx512bw", "avx512vl"},
}

#: open loop: three plants, 1 s each, whole 1 ms advances and 0.2 + 0.8 ms ones (cached
#: step lengths, the Taylor remainder), a command that crosses the backlash gap often: a
#: 10 Hz triangle plus a sawtooth-like sequence (no libm call, so that the libm variant
#: below varies the plant only)
OPEN_LOOP = r"""
import hashlib, json, struct
from drivers.encoder import EncoderParams
from plant_emulator.models import make_plant
from plant_emulator.params import DriveParams, ModularServoParams, RigConfig, ThreeInertiaParams

rigs = {
    "three_inertia": RigConfig(),
    "three_inertia friction": RigConfig(
        model=ThreeInertiaParams(coulomb_nm=0.05, bm=1e-3, cg=0.01)
    ),
    "modular_servo": RigConfig(
        model=ModularServoParams(damping_module=True, inertia_load=True, backlash=True),
        drive=DriveParams(limit=1.0),
    ),
}
out = {}
for name, rig in rigs.items():
    amp = 3.0 if name.startswith("three") else 0.8
    plant = make_plant(rig, EncoderParams())
    h = hashlib.sha256()
    for k in range(1000):
        u = amp * (abs(k % 100 - 50) / 25.0 - 1.0 + 0.2 * ((k * 7919) % 1000 / 500.0 - 1.0))
        if k % 2:
            plant.advance(0.2e-3, u)
            plant.advance(0.8e-3, u)
        else:
            plant.advance(1e-3, u)
        st = plant.state()
        h.update(struct.pack("<9d", *(float(st.get(key, 0.0)) for key in (
            "motor_angle_rad", "motor_speed_rad_s", "gear_angle_rad", "gear_speed_rad_s",
            "load_angle_rad", "load_speed_rad_s", "applied_input", "backlash_contact",
            "motor_stuck"))))
    out[name] = {"sha256": h.hexdigest(), "events": plant.events,
                 "motor_speed_rad_s": plant.motor_speed_rad_s}
print(json.dumps(out))
"""


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8")
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _variants() -> tuple[dict[str, dict[str, str]], list[str]]:
    """(name -> env changes, reasons for kernels left out)."""
    skipped = []
    variants: dict[str, dict[str, str]] = {}
    if os.environ.get("OPENBLAS_CORETYPE"):
        # the machine pins a kernel on purpose (an old OpenBLAS miscomputes or crashes on
        # this CPU otherwise): keep it, vary numpy only
        skipped.append(f"OPENBLAS_CORETYPE={os.environ['OPENBLAS_CORETYPE']} is set here")
        variants["as set"] = {}
    else:
        flags = _cpu_flags()
        for core, needs in CORETYPES.items():
            if needs <= flags:
                variants[core] = {"OPENBLAS_CORETYPE": core}
            else:
                skipped.append(f"{core}: this CPU lacks {' '.join(sorted(needs - flags))}")
    if platform.libc_ver()[0] == "glibc" and "fma" in _cpu_flags():
        # glibc picks FMA variants of exp, log, pow, sin, ... by CPU: take the others
        variants["libm without FMA"] = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA"}
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    present = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    if present:
        # every dispatched SIMD level off: numpy runs its baseline code
        variants["numpy baseline"] = {"NPY_DISABLE_CPU_FEATURES": " ".join(present)}
        if len(present) > 1:  # and only the top level off
            variants[f"numpy without {present[-1]}"] = {"NPY_DISABLE_CPU_FEATURES": present[-1]}
    return variants, skipped


def _run(args: list[str], env_changes: dict[str, str]) -> str:
    env = dict(os.environ)
    env.update(env_changes)
    r = subprocess.run(
        args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert r.returncode == 0, (env_changes, r.returncode, r.stderr[-2000:])
    return r.stdout


@cache
def _open_loop_traces() -> dict[str, dict]:
    variants, _ = _variants()
    return {
        name: json.loads(_run([sys.executable, "-c", OPEN_LOOP], env))
        for name, env in variants.items()
    }


def test_variants_cover_kernels() -> None:
    """Say which kernels this machine cannot run (the test then covers fewer)."""
    variants, skipped = _variants()
    assert len(variants) >= 2, (variants, skipped)
    if skipped:
        print("left out: " + "; ".join(skipped))


def test_open_loop_plant_equal_under_every_kernel() -> None:
    traces = _open_loop_traces()
    names = list(traces)
    first = traces[names[0]]
    for name in names[1:]:
        assert traces[name] == first, f"{name} differs from {names[0]}: {traces[name]} {first}"
    # the runs do cross the gap (what amplifies rounding), stick and slip
    assert all(first[name]["events"] > 50 for name in first), first


@pytest.mark.skipif(
    os.environ.get("OPENBLAS_CORETYPE") is not None, reason="the machine pins a BLAS kernel"
)
def test_hil_sim_equal_under_every_kernel() -> None:
    """The closed loop too: ``hil sim``'s step metrics of the true and the measured speed,
    bit for bit (JSON floats round-trip). The controller's GL sum still calls BLAS's ddot,
    but its last bits vanish in the float32 COMMAND value; the plant's did not."""
    variants, _ = _variants()
    hil = [sys.executable, "-m", "hil.cli", "sim", "--json", "--no-log", "-q"]
    wanted = ("steps", "steps_true_speed", "saturation_share", "events")
    runs = {}
    for name in ("Prescott", "Haswell", "numpy baseline", "libm without FMA"):
        if name in variants:
            summary = json.loads(_run([*hil, "--duration", "1.6"], variants[name]))
            runs[name] = {k: summary[k] for k in wanted}
    assert len(runs) >= 2, runs.keys()
    first = next(iter(runs.values()))
    for name, got in runs.items():
        assert got == first, name


# --- the products -----------------------------------------------------------------------


def _wide(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Signed values over 12 decades, so that the summation order shows in the last bits."""
    return rng.standard_normal(shape) * 10.0 ** rng.uniform(-6, 6, shape)


@pytest.mark.parametrize("shape", [(9, 9, 9), (2, 9, 9), (1, 9, 9), (25, 9, 9), (9, 9, 1)])
def test_matmul_is_the_sum_in_order(shape: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    m, k, n = shape
    a, b = _wide(rng, (m, k)), _wide(rng, (k, n))
    want = np.array([fo.sequential(a.tolist(), col) for col in b.T.tolist()]).T
    assert fo.matmul(a, b).tolist() == want.tolist()


@pytest.mark.parametrize("rows", [2, 9, 25, 298])
def test_per_step_products_are_the_sum_in_order(rows: int) -> None:
    rng = np.random.default_rng(rows)
    a, z = _wide(rng, (rows, 9)), _wide(rng, (9,))
    want = fo.sequential(a.tolist(), z.tolist())
    assert fo.matvec(fo.fixed(a), z).tolist() == want
    assert fo.matvec_into(fo.fixed(a), z, fo.strided_vector(rows)).tolist() == want
    assert fo._matvec_into_loop(a, z, fo.strided_vector(rows)).tolist() == want
    assert fo._matvec_loop(a, z).tolist() == want


@pytest.mark.parametrize(("order", "cols"), [(1, 9), (8, 9), (13, 10), (12, 2)])
def test_vecmat_of_a_strided_result_is_the_sum_in_order(order: int, cols: int) -> None:
    """As the Taylor and switch paths use it: powers of tau times a reshaped slice of a
    matvec_into result (guard rows first, then the polynomial's)."""
    rng = np.random.default_rng(order * cols)
    lead = 3
    a, z = _wide(rng, (lead + (order + 1) * cols, 9)), _wide(rng, (9,))
    e = fo.matvec_into(fo.fixed(a), z, fo.strided_vector(a.shape[0]))
    w = e[lead:].reshape(order + 1, cols)
    p = np.array(fo.powers(0.3, order))
    want = fo.sequential(np.asarray(w).T.tolist(), p.tolist())
    assert fo.vecmat(p, w).tolist() == want
    assert fo._vecmat_loop(p, w).tolist() == want


def test_numpy_loop_is_in_use_here() -> None:
    """On this numpy the fast path is taken (else the plant is slower, not different)."""
    assert fo.SEQUENTIAL_NUMPY
    assert fo.matvec is not fo._matvec_loop


def _fma_matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The same order with fused multiply-adds (exact rational arithmetic, one rounding)."""
    out = []
    for row in np.asarray(a).tolist():
        acc = 0.0
        for u, v in zip(row, x.tolist(), strict=True):
            acc = float(Fraction(acc) + Fraction(u) * Fraction(v))
        out.append(acc)
    return np.array(out)


def _reversed_matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.array(fo.sequential(np.asarray(a)[:, ::-1].tolist(), x[::-1].tolist()))


def _pairwise_matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return np.array([float(np.add.reduce(row * x)) for row in a])


@pytest.mark.parametrize("wrong", [_fma_matvec, _reversed_matvec, _pairwise_matvec])
def test_probe_rejects_another_order_or_fma(wrong) -> None:
    assert fo.sums_in_order(fo._matvec_loop, fo._matvec_into_loop, fo._vecmat_loop)
    assert not fo.sums_in_order(matvec=wrong)
    assert not fo.sums_in_order(matvec_into=lambda a, x, out: wrong(a, x))
    assert not fo.sums_in_order(vecmat=lambda x, a: wrong(np.asarray(a).T.copy(), x))


def test_fixed_refuses_a_one_row_matrix() -> None:
    """A one-row matrix-vector product is a dot, which numpy gives to BLAS even strided."""
    with pytest.raises(ValueError, match="at least 2 x 2"):
        fo.fixed(np.ones((1, 9)))


def test_powers_and_polynomial_in_fixed_order() -> None:
    x = 0.1 + 2.0**-40
    want = [1.0]
    for _ in range(12):
        want.append(want[-1] * x)
    assert fo.powers(x, 12) == want
    rng = np.random.default_rng(5)
    cs = [_wide(rng, (3, 3)) for _ in range(6)]
    acc = cs[-1] * want[5]
    for j in range(4, -1, -1):
        acc = acc + cs[j] * want[j]
    assert fo.polynomial(cs, x).tolist() == acc.tolist()


def test_dot_is_correctly_rounded() -> None:
    row = np.array([1.0, 2.0**-53, 2.0**-53, -1.0])
    x = np.ones(4)
    assert fo.dot(row, x) == 2.0**-52  # the exact sum of the products
