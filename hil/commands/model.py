"""`hil model info CONFIG [--json]`: the rig's linear model with the backlash in contact."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import scipy.linalg
import scipy.signal

from hil.commands.common import finite
from hil.config import load_config
from hil.schema import ConfigError
from plant_emulator.models import Chain, chain_from_params, linear_model

HELP = "the rig's linear model: transfer function, poles, resonances"
DESCRIPTION = (
    "Linear model of the configured rig from the drive command (its unit: Nm, normalised or V)"
    " to the motor speed (rad/s), backlash in contact, drive lag included. Resonances and"
    " anti-resonances are the natural frequencies |p| of the complex pole and zero pairs"
    " (rigid-body mode left out). --json is strict JSON: dc_gain is null for a rigid-body"
    " integrator; a model whose numbers are not finite in floating point (parameters at"
    " extreme scales) is a config error (status 2), never NaN."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="transfer function, poles, zeros, resonances, DC gain")
    info.add_argument("config", help="YAML experiment config (its rig: section)")
    info.add_argument(
        "--json", action="store_true", help="print strict JSON (non-finite values as null)"
    )
    info.set_defaults(_run=run_info)


def run(args: argparse.Namespace) -> int:
    return args._run(args)


def _zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Invariant zeros: finite generalised eigenvalues of the Rosenbrock pencil."""
    n = a.shape[0]
    top = np.hstack([a, b])
    bot = np.hstack([c, d])
    pencil = np.vstack([top, bot])
    e = np.zeros_like(pencil)
    e[:n, :n] = np.eye(n)
    vals = scipy.linalg.eigvals(pencil, e)
    return np.sort_complex(vals[np.isfinite(vals)])


def _clean_poly(coeffs: np.ndarray, w: float) -> np.ndarray:
    """Zero the rounding noise: terms whose size at |s| = w is < 1e-10 of the largest."""
    deg = len(coeffs) - 1
    size = np.abs(coeffs) * w ** np.arange(deg, -1, -1, dtype=float)
    out = np.where(size < 1e-10 * size.max(), 0.0, coeffs)
    first = int(np.argmax(out != 0.0))
    return out[first:]


def _clean_roots(roots: np.ndarray, scale: float) -> np.ndarray:
    """Real or imaginary parts below 1e-10 of the largest root (rounding) become 0."""
    tol = 1e-10 * scale
    re = np.where(np.abs(roots.real) < tol, 0.0, roots.real)
    im = np.where(np.abs(roots.imag) < tol, 0.0, roots.imag)
    return np.sort_complex(re + 1j * im)


def _pairs(roots: np.ndarray, tol: float) -> list[float]:
    """Natural frequencies of the complex pairs (upper half-plane), ascending."""
    return sorted(float(abs(r)) for r in roots if r.imag > tol * max(abs(r), 1.0))


def _numbers(value):
    if isinstance(value, float):
        yield value
    elif isinstance(value, list | tuple):
        for v in value:
            yield from _numbers(v)


def model_info(chain: Chain) -> dict:
    """Everything `hil model info` prints, as plain data.

    A model whose matrices, coefficients, roots or gains are not finite in floating point,
    or whose eigenvalues do not converge (parameters at extreme scales), is a
    :class:`ConfigError` on ``rig.model``.
    """
    try:
        with np.errstate(all="ignore"):
            out = _model_info(chain)
    except (np.linalg.LinAlgError, ArithmeticError, ValueError) as exc:
        raise ConfigError(
            "rig.model",
            chain.description,
            f"the linear model cannot be computed in floating point ({type(exc).__name__}: "
            f"{exc}); parameters at extreme scales?",
        ) from None
    bad = [
        k
        for k in ("numerator", "denominator", "poles", "zeros", "dc_gain", "integrator_gain")
        if any(not math.isfinite(x) for x in _numbers(out.get(k)))
    ]
    if bad:
        raise ConfigError(
            "rig.model",
            chain.description,
            f"the linear model is not finite in floating point ({', '.join(bad)}); "
            "parameters at extreme scales?",
        )
    return out


def _model_info(chain: Chain) -> dict:
    a, b, c, d = linear_model(chain)
    if not np.all(np.isfinite(a)) or not np.all(np.isfinite(b)):
        raise ValueError("the state-space matrices are not finite")
    poles = np.sort_complex(np.linalg.eigvals(a))
    zeros = _zeros(a, b, c, d)
    scale = max(float(np.max(np.abs(poles))), 1.0)
    rigid = [p for p in poles if abs(p) <= 1e-9 * scale]
    num, den = scipy.signal.ss2tf(a, b, c, d)
    num = np.atleast_1d(num[0])
    w = max([scale] + [abs(z) for z in zeros])
    num = _clean_poly(num / den[0], w)
    den = _clean_poly(den / den[0], w)
    poles = _clean_roots(poles, scale)
    zeros = _clean_roots(zeros, w)
    dc = None if rigid else float((d - c @ np.linalg.solve(a, b))[0, 0])
    out = {
        "description": chain.description,
        "input_unit": chain.input_unit,
        "output": "motor speed, rad/s",
        "numerator": [float(x) for x in num],
        "denominator": [float(x) for x in den],
        "poles": [_cplx(p) for p in poles],
        "zeros": [_cplx(z) for z in zeros],
        "resonances_rad_s": _pairs(poles, 1e-9),
        "antiresonances_rad_s": _pairs(zeros, 1e-9),
        "dc_gain": dc,
        "rigid_body_modes": len(rigid),
    }
    if rigid:
        j_total = sum(chain.inertias)
        out["integrator_gain"] = chain.input_gain * chain.input_scale / j_total
    if "time_constant_s" in chain.extra:
        out["time_constant_s"] = chain.extra["time_constant_s"]
    if chain.lag_s > 0:
        out["drive_lag_s"] = chain.lag_s
    return out


def _cplx(z: complex) -> list[float] | float:
    z = complex(z)
    return float(z.real) if z.imag == 0.0 else [float(z.real), float(z.imag)]


def _poly(coeffs: list[float]) -> str:
    deg = len(coeffs) - 1
    terms = []
    for i, cf in enumerate(coeffs):
        p = deg - i
        if cf == 0.0:
            continue
        s = "" if p == 0 else ("s" if p == 1 else f"s^{p}")
        terms.append(f"{cf:.6g}" + (f" {s}" if s else ""))
    return " + ".join(terms).replace("+ -", "- ") or "0"


def _fmt_root(r) -> str:
    if isinstance(r, list):
        return f"{r[0]:.6g} {'+' if r[1] >= 0 else '-'} {abs(r[1]):.6g}j"
    return f"{r:.6g}"


def _freqs(ws: list[float]) -> str:
    if not ws:
        return "none"
    return ", ".join(f"{w:.6g} rad/s ({w / (2 * math.pi):.4g} Hz)" for w in ws)


def run_info(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    chain = chain_from_params(cfg.rig.model, cfg.rig.drive)
    info = model_info(chain)
    if args.json:
        print(json.dumps(finite(info), indent=2, allow_nan=False))
        return 0
    print(f"rig: {cfg.rig.model.type}: {info['description']}")
    print(
        f"input: drive command ({info['input_unit']}), output: {info['output']}, backlash in contact"
    )
    print(f"G(s) = ({_poly(info['numerator'])}) / ({_poly(info['denominator'])})")
    print("poles: " + ", ".join(_fmt_root(p) for p in info["poles"]))
    print("zeros: " + (", ".join(_fmt_root(z) for z in info["zeros"]) or "none"))
    print("resonances: " + _freqs(info["resonances_rad_s"]))
    print("anti-resonances: " + _freqs(info["antiresonances_rad_s"]))
    if info["dc_gain"] is None:
        print(
            f"DC gain: infinite (rigid-body integrator, G(s) -> {info['integrator_gain']:.6g} / s;"
            " no damping to ground)"
        )
    else:
        print(f"DC gain: {info['dc_gain']:.6g} rad/s per {info['input_unit']}")
    if "time_constant_s" in info:
        print(f"time constant: {info['time_constant_s']:.6g} s")
    if "drive_lag_s" in info:
        print(f"drive lag: {info['drive_lag_s']:.6g} s (included above)")
    return 0
