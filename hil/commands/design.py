"""`hil design fopi|kessler|cdm ... [--json]`: the papers' controller designs.

Infeasible requests exit with status 2 and a message that states the feasible range.
"""

from __future__ import annotations

import argparse
import json
import sys

from hil.control.design import DesignError, cdm_pid, design_fopi, kessler_pi
from hil.control.fopi import compare_realisations

HELP = "controller design: Dulf FO-PI, Kessler PI, CDM PID (Ma & Hori eq. 14)"
DESCRIPTION = """\
Controller design from the papers (corrected forms, see docs/papers.md):

  hil design fopi --plant-gain 194 --plant-tau 0.06025 --wgc 3 --alpha 0.95 --k 0.95 \\
                  --approx crone1 --order 2 --band 0.3 30
  hil design kessler --plant-gain 194 --plant-tau 0.06025
  hil design cdm --jm 0.0007 --jg 0.0034 --jl 0.0029 --ks 198.49
  hil design approx --exponent -0.95 --band 0.3 30 --order 2 --period 0.001 --memory 10000

--wgc is Dulf's design frequency, where |C P| = k/sqrt(1-k^2) and angle(C P) = -90 deg
are imposed; the loop's true gain crossover and phase margin are computed and printed.
"""

EXIT_INFEASIBLE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="design_command", metavar="DESIGN", required=True)
    f = sub.add_parser(
        "fopi", help="Dulf's optimum-magnitude FO-PI Kp + Ki/s^alpha for K/(T s + 1)"
    )
    f.add_argument("--plant-gain", type=float, required=True, metavar="K")
    f.add_argument("--plant-tau", type=float, required=True, metavar="T", help="time constant, s")
    f.add_argument("--wgc", type=float, required=True, metavar="W", help="design frequency, rad/s")
    f.add_argument(
        "--alpha",
        type=float,
        required=True,
        metavar="A",
        help="fractional order (free choice above alpha_min)",
    )
    f.add_argument(
        "--k",
        type=float,
        required=True,
        metavar="KAPPA",
        help="closed-loop magnitude at W, 0 < k < 1",
    )
    f.add_argument(
        "--approx", choices=("crone1", "oustaloup"), help="also give a rational approximant"
    )
    f.add_argument(
        "--order",
        type=int,
        default=2,
        metavar="N",
        help="crone1: zero/pole pairs; oustaloup: N (2N+1 pairs); default 2",
    )
    f.add_argument(
        "--band",
        type=float,
        nargs=2,
        metavar=("WB", "WH"),
        help="approximation band, rad/s (default W/10, 10 W)",
    )
    f.add_argument("--json", action="store_true")
    f.set_defaults(_run=run_fopi)
    k = sub.add_parser("kessler", help="Kessler's optimum-magnitude PI 1/(Ti s) for K/(T s + 1)")
    k.add_argument("--plant-gain", type=float, required=True, metavar="K")
    k.add_argument("--plant-tau", type=float, required=True, metavar="T")
    k.add_argument("--json", action="store_true")
    k.set_defaults(_run=run_kessler)
    ap = sub.add_parser(
        "approx",
        help="error of every realisation of s^A (CRONE, Oustaloup, Tustin/ZOH, GL, constant-cost)",
    )
    ap.add_argument(
        "--exponent",
        type=float,
        required=True,
        metavar="A",
        help="s^A: -0.95 for Dulf's integral, 0.05 for its split part",
    )
    ap.add_argument(
        "--band",
        type=float,
        nargs=2,
        default=(0.3, 30.0),
        metavar=("WB", "WH"),
        help="rad/s (default 0.3 30)",
    )
    ap.add_argument(
        "--order", type=int, default=2, metavar="N", help="crone1 pairs / Oustaloup N (default 2)"
    )
    ap.add_argument("--period", type=float, default=0.001, metavar="T", help="s (default 0.001)")
    ap.add_argument(
        "--memory",
        type=int,
        default=10000,
        metavar="L",
        help="GL memory in samples (default 10000)",
    )
    ap.add_argument("--prewarp", type=float, metavar="W", help="Tustin prewarp frequency, rad/s")
    ap.add_argument("--json", action="store_true")
    ap.set_defaults(_run=run_approx)
    c = sub.add_parser("cdm", help="CDM PID of Ma & Hori eq. (14) on the two-inertia model")
    for name in ("jm", "jg", "jl"):
        c.add_argument(f"--{name}", type=float, required=True, help="kg m^2")
    c.add_argument("--ks", type=float, required=True, help="shaft stiffness, Nm/rad")
    c.add_argument("--json", action="store_true")
    c.set_defaults(_run=run_cdm)


def run(args: argparse.Namespace) -> int:  # pragma: no cover - subcommands set _run
    return EXIT_INFEASIBLE


def _fail(args: argparse.Namespace, exc: Exception) -> int:
    print(f"hil design {args.design_command}: infeasible: {exc}", file=sys.stderr)
    return EXIT_INFEASIBLE


def run_fopi(args: argparse.Namespace) -> int:
    try:
        d = design_fopi(
            args.plant_gain,
            args.plant_tau,
            args.wgc,
            args.k,
            args.alpha,
            approx_kind=args.approx,
            order=args.order,
            band=tuple(args.band) if args.band else None,
        )
    except (DesignError, ValueError) as exc:
        return _fail(args, exc)
    out = d.as_dict()
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"FO-PI C(s) = Kp + Ki/s^alpha for {args.plant_gain:g}/({args.plant_tau:g} s + 1)")
    print(
        f"  Kp = {d.kp:.8g}   Ki = {d.ki:.8g}   alpha = {d.alpha:g}  (alpha_min = {d.alpha_min:.6f})"
    )
    print(
        f"  imposed at w = {d.wgc:g} rad/s: |CP| = k/sqrt(1-k^2) with k = {d.k:g}, angle(CP) = -90 deg"
    )
    print(
        f"  exact fractional controller: gain crossover {d.margins.gain_crossover_rad_s:.6g} rad/s, "
        f"phase margin {d.margins.phase_margin_deg:.3f} deg"
    )
    if d.approx:
        a = d.approx
        print(
            f"  {a['kind']} approximant (order {a['order']}, band {a['band_rad_s'][0]:g}..{a['band_rad_s'][1]:g} rad/s):"
        )
        print("    num = " + " ".join(f"{x:.6g}" for x in a["num"]))
        print("    den = " + " ".join(f"{x:.6g}" for x in a["den"]))
        print(
            f"    gain crossover {a['gain_crossover_rad_s']:.6g} rad/s, phase margin {a['phase_margin_deg']:.3f} deg, "
            f"DC gain {a['dc_gain']:.6g} (steady-state error {a['steady_state_error_pct']:.3f} %)"
        )
        e = a["s_alpha_error"]
        print(
            f"    s^-alpha over the band: max |mag error| {e['max_mag_db']:.3f} dB, max |phase error| {e['max_phase_deg']:.3f} deg"
        )
    return 0


def run_kessler(args: argparse.Namespace) -> int:
    try:
        d = kessler_pi(args.plant_gain, args.plant_tau)
    except (DesignError, ValueError) as exc:
        return _fail(args, exc)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(f"Kessler PI C(s) = 1/(Ti s): Ti = {d['ti']:.6g} s (Ki = {d['ki']:.8g})")
        print(
            f"  gain crossover {d['gain_crossover_rad_s']:.6g} rad/s, phase margin {d['phase_margin_deg']:.3f} deg"
        )
    return 0


def run_cdm(args: argparse.Namespace) -> int:
    try:
        d = cdm_pid(args.jm, args.jg, args.jl, args.ks)
    except (DesignError, ValueError) as exc:
        return _fail(args, exc)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print("CDM PID (Ma & Hori eq. 14, two-inertia J_M = Jm + Jg, J_L = Jl):")
        print(f"  Kp = {d['kp']:.6g}   Ki = {d['ki']:.6g}   Kd = {d['kd']:.6g}")
    return 0


def run_approx(args: argparse.Namespace) -> int:
    try:
        rows = compare_realisations(
            args.exponent,
            args.period,
            band=tuple(args.band),
            order=args.order,
            memory=args.memory,
            prewarp=args.prewarp,
        )
    except (DesignError, ValueError) as exc:
        return _fail(args, exc)
    if args.json:
        print(
            json.dumps(
                [
                    {
                        "realisation": name,
                        "max_mag_db": e.max_mag_db,
                        "max_phase_deg": e.max_phase_deg,
                        "dc_gain": e.dc_gain,
                    }
                    for name, e in rows
                ],
                indent=2,
            )
        )
        return 0
    wb, wh = args.band
    print(
        f"s^{args.exponent:g} over [{wb:g}, {wh:g}] rad/s, T = {args.period:g} s: error against (jw)^{args.exponent:g}"
    )
    print(f"  {'realisation':<30} {'max |mag| dB':>13} {'max |phase| deg':>16} {'DC gain':>12}")
    for name, e in rows:
        print(f"  {name:<30} {e.max_mag_db:>13.3f} {e.max_phase_deg:>16.3f} {e.dc_gain:>12.6g}")
    return 0
