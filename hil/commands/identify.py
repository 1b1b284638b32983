"""`hil identify CONFIG --excite step|chirp|prbs [--sim] [--json] [--out FRAGMENT.yaml]`.

Open-loop identification through the daemon's own loop (hil/commands/openloop.py): the
excitation is the command, within the config's limits around an operating point, logged to
MCAP as any run. Closed-loop excitation (added to a controller's setpoint) is not supported:
the fits below assume the command is independent of the measurement noise.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from hil.commands.common import (
    Progress,
    add_common_arguments,
    checked_duration,
    finite,
    open_log,
    writing_to,
)
from hil.config import load_config
from hil.schema import ConfigError

HELP = "identify the plant: step/chirp/PRBS excitation, first-order and resonance fits"
DESCRIPTION = """\
Excite CONFIG's rig open loop (the command is the excitation; the controller is not used),
log the run to MCAP, and fit:
  - first order k e^(-sL)/(Ts+1) (output-error least squares; 95 % intervals from the
    residuals' covariance), with the normalised RMS fit on the held-out tail of the run;
  - for chirp and PRBS, the H1 frequency response with its coherence and a two- or
    three-inertia resonance model (resonances, anti-resonances, damping).
--sim runs against CONFIG's embedded emulator, lockstep (any machine); without it the run
is `hil run`'s, on the config's bus, and needs the operator's --arm (status 2 otherwise).
--out writes a config fragment (rig.model) and the `hil design` command lines to use it.
A first order is reported as not describing the rig (`first_order.describes_rig` false and
`first_order.why_not` in --json, no dc_motor model in the fragment) when its held-out fit is
under 50 % or its T is longer than the data it was fitted on (an integrator within the run:
k and T are then not identified separately).
Exit status: 0 when the run and the first-order fit succeed, 1 on a FAULT or a failed fit,
2 for a bad config or option."""

EXCITATIONS = ("step", "chirp", "prbs")
# Below this held-out fit (normalised RMS, %) the first order's k and T describe nothing.
FIRST_ORDER_MIN_FIT_PCT = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hil.commands.common import add_bus_arguments

    parser.add_argument("config", help="YAML experiment config")
    parser.add_argument("--excite", choices=EXCITATIONS, required=True, help="excitation signal")
    parser.add_argument("--sim", action="store_true", help="against the embedded emulator")
    parser.add_argument("--arm", action="store_true", help="operator's arming (real rig)")
    parser.add_argument(
        "--lockstep", action="store_true", help="real bus, simulated clock (hil emulate --lockstep)"
    )
    parser.add_argument(
        "--offset",
        type=float,
        metavar="U0",
        help="operating point, command units "
        "(default: 0.4 x limits.output_max for voltage rigs, 0 for torque rigs)",
    )
    parser.add_argument(
        "--amplitude",
        type=float,
        metavar="A",
        help="excursion around U0 (default 0.5 x output_max)",
    )
    parser.add_argument("--bit-s", type=float, metavar="S", help="PRBS bit time (default: T)")
    parser.add_argument("--prbs-order", type=int, default=12, help="PRBS register bits (2..24)")
    parser.add_argument("--f0", type=float, default=1.0, metavar="HZ", help="chirp start")
    parser.add_argument("--f1", type=float, metavar="HZ", help="chirp end (default 0.45/T)")
    parser.add_argument("--settle", type=float, default=0.5, metavar="S", help="at U0 first")
    parser.add_argument(
        "--modes",
        type=int,
        choices=(0, 1, 2),
        help="resonance pairs to fit (0: none; "
        "default 2 for a three-inertia config, 1 for a modular servo with backlash, else 0)",
    )
    parser.add_argument("--holdout", type=float, default=0.4, help="held-out tail fraction")
    parser.add_argument("--max-delay", type=float, default=0.05, metavar="S", help="delay bound")
    parser.add_argument("--nperseg", type=int, default=4096, help="Welch segment length")
    parser.add_argument("--seed", type=int, default=0, help="encoder-noise seed (--sim)")
    parser.add_argument("--out", metavar="FRAGMENT.yaml", help="write the identified fragment")
    add_common_arguments(parser)
    add_bus_arguments(parser)


def _default_duration(excite: str) -> float:
    return 4.0 if excite == "step" else 10.0


def excitation(args, cfg) -> np.ndarray:
    """The command table the options ask for (ConfigError naming the option when not)."""
    from hil.ident.excitation import ExcitationError, chirp_signal, prbs_signal, step_signal

    t = cfg.timing.period_s
    lim = cfg.limits
    voltage = lim.command_mode == "voltage"
    u0 = args.offset if args.offset is not None else (0.4 * lim.output_max if voltage else 0.0)
    amp = args.amplitude if args.amplitude is not None else 0.5 * lim.output_max
    dur = (
        _default_duration(args.excite)
        if args.duration is None
        else checked_duration(cfg, args.duration)
    )
    band = {"u0": u0, "amplitude": amp, "lower": lim.lower, "upper": lim.output_max}
    try:
        if args.excite == "step":
            return step_signal(dur, t, **band)
        if args.excite == "chirp":
            f1 = args.f1 if args.f1 is not None else 0.45 / t
            return chirp_signal(dur, t, **band, f0_hz=args.f0, f1_hz=f1, settle_s=args.settle)
        bit = args.bit_s if args.bit_s is not None else t
        return prbs_signal(
            dur,
            t,
            **band,
            bit_cycles=max(1, round(bit / t)),
            order=args.prbs_order,
            settle_s=args.settle,
        )
    except ExcitationError as exc:
        raise ConfigError(
            f"--{args.excite}", f"offset {u0:g}, amplitude {amp:g}", str(exc)
        ) from None


def check_options(args, cfg) -> None:
    """Every numeric option in range before anything runs (a bad one: status 2)."""
    import math

    t = cfg.timing.period_s
    rules = [
        ("--holdout", args.holdout, 0.05 <= args.holdout <= 0.8, "must be 0.05..0.8"),
        ("--max-delay", args.max_delay, 0 < args.max_delay <= 1.0, "must be > 0 and <= 1 s"),
        ("--nperseg", args.nperseg, 64 <= args.nperseg <= 1 << 20, "must be 64..1048576"),
        ("--settle", args.settle, 0 <= args.settle <= 60, "must be 0..60 s"),
        ("--prbs-order", args.prbs_order, 2 <= args.prbs_order <= 24, "must be 2..24"),
    ]
    if args.bit_s is not None:
        rules.append(("--bit-s", args.bit_s, t <= args.bit_s <= 60, f"must be {t:g}..60 s"))
    for name, value, ok, allowed in rules:
        if not (ok and math.isfinite(value)):
            raise ConfigError(name, value, allowed)


def _modes(args, cfg) -> int:
    if args.modes is not None:
        return args.modes
    m = cfg.rig.model
    if m.type == "three_inertia":
        return 2
    return 1 if m.type == "modular_servo" and m.backlash else 0


def analyse(args, cfg, cycles: dict) -> dict:
    """The fits of one run's kept cycles: first order (held out) and the resonances."""
    from hil.commands.openloop import running_slice
    from hil.ident import fit_first_order, nrmse_fit_pct, simulate_first_order

    t = cfg.timing.period_s
    u = np.where(cycles["command_mode"] != 0, cycles["command_applied"], 0.0).astype(float)
    y = cycles["speed_rad_s"].astype(float)
    cut = int(round((1.0 - args.holdout) * y.size))
    fo = fit_first_order(u, y, t, max_delay_s=args.max_delay, fit_slice=slice(0, cut))
    y_hat = simulate_first_order(u, t, fo.gain, fo.tau_s, fo.delay_s)
    out = {
        "first_order": fo.as_dict(),
        "held_out": {"from_s": cut * t, "samples": int(y.size - cut)},
    }
    out["held_out"]["fit_pct"] = nrmse_fit_pct(y[cut:], y_hat[cut:])
    why_not = first_order_why_not(fo.tau_s, out["held_out"]["fit_pct"], cut * t)
    out["first_order"]["describes_rig"] = why_not is None
    if why_not is not None:
        out["first_order"]["why_not"] = why_not
    out["fit_pct_on_fit_data"] = nrmse_fit_pct(y[:cut], y_hat[:cut])
    modes = _modes(args, cfg)
    if args.excite != "step" and modes:
        sl = running_slice(cycles)
        out["resonance"] = _resonance(args, cfg, u[sl], y[sl], modes)
    return out


def first_order_why_not(tau_s: float, held_out_fit_pct: float, fitted_s: float) -> str | None:
    """Why a fitted first order is no description of the rig, or None when it is one."""
    if not held_out_fit_pct >= FIRST_ORDER_MIN_FIT_PCT:
        return f"held-out fit {held_out_fit_pct:.1f} % is under {FIRST_ORDER_MIN_FIT_PCT:g} %"
    if not tau_s <= fitted_s:
        return (
            f"T = {tau_s:.3g} s is longer than the {fitted_s:.3g} s fitted: an integrator "
            "within this run, k and T not identified separately"
        )
    return None


def _resonance(args, cfg, u, y, modes: int) -> dict:
    from hil.ident import estimate_frf, fit_resonances

    t = cfg.timing.period_s
    frf = estimate_frf(u, y, t, nperseg=args.nperseg)
    integrator = cfg.rig.model.type == "three_inertia" and not any(
        getattr(cfg.rig.model, k) for k in ("bm", "bg", "bl")
    )
    band = (args.f0, args.f1 if args.f1 is not None else 0.45 / t)
    try:
        fit = fit_resonances(
            frf,
            t,
            modes=modes,
            integrator=integrator,
            band_hz=band,
            delay_s=cfg.command_delay_s,
        )
    except ValueError as exc:
        return {"error": str(exc), "median_coherence": float(np.median(frf.coherence))}
    return {
        **fit.as_dict(),
        "modes": modes,
        "segments": frf.segments,
        "median_coherence": float(np.median(frf.coherence)),
    }


def true_values(cfg) -> dict:
    """What the emulator plays (--sim): `hil model info`'s model, the first order's k, T
    and delay where the rig is one."""
    from hil.commands.model import model_info
    from plant_emulator.models import chain_from_params

    info = model_info(chain_from_params(cfg.rig.model, cfg.rig.drive))
    out = {
        "resonances_rad_s": info["resonances_rad_s"],
        "antiresonances_rad_s": info["antiresonances_rad_s"],
        "dc_gain": info["dc_gain"],
        "command_delay_s": cfg.command_delay_s,
    }
    if cfg.rig.model.type == "dc_motor":
        out["first_order"] = {
            "gain": cfg.rig.model.gain,
            "tau_s": cfg.rig.model.tau_s,
            "delay_s": cfg.command_delay_s + cfg.rig.drive.lag_s,
        }
    return out


def fragment(config_path: str, excite: str, result: dict) -> str:
    """A config fragment (``rig.model``) and the `hil design` lines for it: the three-inertia
    chain when two modes with a rigid-body integrator were fitted, else the first order."""
    fo = result["first_order"]
    k, tau = fo["gain"], fo["tau_s"]
    lines = [
        f"# identified by `hil identify {config_path} --excite {excite}`",
        f"# first order: k = {k:.6g} +- {fo['gain_ci95']:.2g}, T = {tau:.6g} +- "
        f"{fo['tau_ci95_s']:.2g} s, delay {fo['delay_s']:.3g} s; held-out fit "
        f"{result['held_out']['fit_pct']:.1f} %",
    ]
    res = result.get("resonance") or {}
    for i, (wp, wz) in enumerate(
        zip(res.get("resonances_rad_s", []), res.get("antiresonances_rad_s", []), strict=False)
    ):
        lines.append(f"# mode {i + 1}: anti-resonance {wz:.6g} rad/s, resonance {wp:.6g} rad/s")
    chain = _chain(res)
    if chain is not None:
        lines.append(
            f"#   hil design cdm --jm {chain['jm']:.6g} --jg {chain['jg']:.6g} "
            f"--jl {chain['jl']:.6g} --ks {chain['ks']:.6g}"
        )
        lines += ["rig:", "  model:", "    type: three_inertia"]
        lines += [f"    {key}: {chain[key]:.6g}" for key in ("jm", "jg", "jl", "kg", "ks")]
        return "\n".join(lines) + "\n"
    if not fo.get("describes_rig", True):
        lines.append(f"# no model: the first order does not describe this rig: {fo['why_not']}")
        return "\n".join(lines) + "\n"
    lines += [
        f"#   hil design kessler --plant-gain {k:.6g} --plant-tau {tau:.6g}",
        f"#   hil design fopi --plant-gain {k:.6g} --plant-tau {tau:.6g} --wgc 3 --alpha 0.95 --k 0.95",
        "rig:",
        "  model:",
        "    type: dc_motor",
        f"    gain: {k:.6g}",
        f"    tau_s: {tau:.6g}",
    ]
    return "\n".join(lines) + "\n"


def _chain(res: dict) -> dict | None:
    """The three-inertia chain of a two-mode fit with a rigid-body integrator, or None."""
    from hil.ident.chain import three_inertia

    if not res.get("integrator") or len(res.get("resonances_rad_s", [])) != 2:
        return None
    try:
        return three_inertia(
            1.0 / res["gain"], res["antiresonances_rad_s"], res["resonances_rad_s"]
        )[0]
    except ValueError:
        return None


def run(args: argparse.Namespace) -> int:
    wall0 = time.perf_counter()
    cfg = load_config(args.config)
    if not args.sim and not args.arm:
        raise ConfigError(
            "--arm", False, "identification on a real rig needs the operator's --arm (or use --sim)"
        )
    check_options(args, cfg)
    table = excitation(args, cfg)
    sink = open_log(args, cfg, len(table) * cfg.timing.period_s + 1.0, "hil identify")
    progress = Progress(f"hil identify {Path(args.config).name}", args.quiet or args.json)
    try:
        run_ = _play(args, cfg, table, sink, progress)
    finally:
        progress.done()
        res = sink.close()
    out = {
        "config": str(args.config),
        "excite": args.excite,
        "mode": "sim" if args.sim else "rig",
        "state": run_.result.state,
        "reason": run_.result.reason,
        "cycles": int(run_.result.cycles),
        "log": None if res.path is None else str(res.path),
        "log_complete": res.complete,
    }
    status = 0
    try:
        out.update(analyse(args, cfg, run_.cycles))
    except (ValueError, RuntimeError) as exc:
        out["error"] = str(exc)
        status = 1
    if args.sim:
        out["true"] = true_values(cfg)
    out["wall_s"] = time.perf_counter() - wall0
    if args.out and "first_order" in out:
        with writing_to("--out", args.out):
            Path(args.out).write_text(fragment(str(args.config), args.excite, out))
        out["fragment"] = args.out
    _emit(out, args.json)
    if run_.result.state not in ("finished", "stopped"):
        status = 1
    return status


def _play(args, cfg, table, sink, progress):
    from hil.commands.openloop import run_bus_table, run_sim_table
    from hil.mcapio import CONFIG, config_record

    sink.put(
        CONFIG,
        config_record(cfg, source=str(args.config)),
        0 if args.sim or args.lockstep else None,
    )
    if args.sim:
        from hil.commands.common import Stopper

        with Stopper() as stop:
            return run_sim_table(
                cfg, table, sink, seed=args.seed, should_stop=stop, on_progress=progress
            )
    return run_bus_table(args, cfg, table, sink, on_progress=progress)


def _ci(value: float, half: float, unit: str = "") -> str:
    return f"{value:.6g} +- {half:.2g}{unit} (95 %)"


def _emit(out: dict, as_json: bool) -> None:
    if as_json:
        import json

        print(json.dumps(finite(out), indent=1, default=str, allow_nan=False))
        return
    p = print
    p(f"hil identify: {out['config']} --excite {out['excite']} ({out['mode']}): {out['state']}")
    if "error" in out:
        p(f"  fit failed: {out['error']}", file=sys.stderr)
        return
    fo = out["first_order"]
    p(f"  first order k e^(-sL)/(Ts+1): k = {_ci(fo['gain'], fo['gain_ci95'])}")
    p(
        f"    T = {_ci(fo['tau_s'], fo['tau_ci95_s'], ' s')}, L = {_ci(fo['delay_s'], fo['delay_ci95_s'], ' s')}"
    )
    ho = out["held_out"]
    p(
        f"    held-out fit {ho['fit_pct']:.1f} % (normalised RMS, {ho['samples']} samples from {ho['from_s']:g} s)"
    )
    if not fo.get("describes_rig", True):
        p(f"    the first order does not describe this rig: {fo['why_not']}")
    res = out.get("resonance")
    if res and "error" not in res:
        for i, (wp, wz) in enumerate(
            zip(res["resonances_rad_s"], res["antiresonances_rad_s"], strict=True)
        ):
            p(
                f"  mode {i + 1}: resonance "
                f"{_ci(wp, res['resonances_ci95_rad_s'][i], ' rad/s')}, damping "
                f"{res['resonance_damping'][i]:.3g}; anti-resonance "
                f"{_ci(wz, res['antiresonances_ci95_rad_s'][i], ' rad/s')}, damping "
                f"{res['antiresonance_damping'][i]:.3g}"
            )
        p(
            f"    median coherence {res['median_coherence']:.2f}, log-FRF fit {res['log_frf_fit_pct']:.1f} %"
        )
    elif res:
        p(f"  resonance fit: {res['error']}")
    if "true" in out:
        tr = out["true"]
        p(
            f"  emulator's truth: resonances {tr['resonances_rad_s']}, anti-resonances {tr['antiresonances_rad_s']}"
        )
        if "first_order" in tr:
            p(
                f"    first order k = {tr['first_order']['gain']:g}, T = {tr['first_order']['tau_s']:g} s"
            )
    if out.get("log"):
        p(f"  log {out['log']}" + ("" if out["log_complete"] else " (INCOMPLETE)"))
    if out.get("fragment"):
        p(f"  fragment {out['fragment']}")
