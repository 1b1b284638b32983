"""`hil commission CONFIG [--sim] [--arm] [--json]`: the checks before tuning, open loop.

A small command pulse each way within the limits, through the daemon's own loop
(hil/commands/openloop.py), then four checks, each pass or fail:

- sign: the count rate rises during the positive pulse and falls during the negative one
  (rates, not counts: an undamped rig still coasts forward through the negative pulse);
- counts/rev: the count change per motor revolution against ``encoder.pulses_per_rev x
  quadrature``, within 1 %; the revolution is the emulator's true motor angle (``--sim``);
  on a real rig it needs an external reference and is reported "not checked";
- encoder noise: the count's peak-to-peak at standstill (before the pulses), at most
  ``--noise-max-counts`` (default 1: the floor quantisation alone);
- watchdog: the daemon stops sending COMMAND while a pulse is applied; the rig must latch
  ``watchdog_tripped`` within ``rig.watchdog_s`` + 2 periods (and, with --sim, its applied
  input is zero).

``--sim-rig RIG.yaml`` makes the emulator play another config than the daemon believes (a
drill: a reversed encoder, a wrong counts/rev); the checks must then fail.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from hil.commands.common import add_bus_arguments, finite, open_log
from hil.config import load_config
from hil.schema import ConfigError

HELP = "commissioning checks: sign, counts/rev, encoder noise, the rig's watchdog"
DESCRIPTION = __doc__.split("\n", 2)[2]

#: phases of the pulse table, in s: standstill, +pulse, rest, -pulse, rest, then the drill
STANDSTILL_S = 0.3
REST_S = 0.3
#: cycles over which the count rate is taken, before and at the end of a pulse
RATE_CYCLES = 10


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="YAML experiment config")
    parser.add_argument("--sim", action="store_true", help="against the embedded emulator")
    parser.add_argument("--arm", action="store_true", help="operator's arming (real rig)")
    parser.add_argument(
        "--lockstep", action="store_true", help="real bus, simulated clock (hil emulate --lockstep)"
    )
    parser.add_argument("--pulse", type=float, metavar="U", help="default 0.2 x output_max")
    parser.add_argument("--pulse-s", type=float, default=0.2, metavar="S", help="pulse length")
    parser.add_argument("--noise-max-counts", type=float, default=1.0, help="standstill p-p")
    parser.add_argument(
        "--sim-rig", metavar="RIG.yaml", help="--sim: the config the emulator plays"
    )
    parser.add_argument("--json", action="store_true", help="print the table as JSON")
    parser.add_argument("--no-log", action="store_true", help="write no MCAP log")
    parser.add_argument("--log-dir", metavar="DIR", help="log folder (default: logging.dir)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    add_bus_arguments(parser)


def pulse_table(cfg, pulse: float, pulse_s: float) -> tuple[np.ndarray, dict[str, slice]]:
    """The command table and where each phase is in it (table indices)."""
    lim = cfg.limits
    if not (math.isfinite(pulse) and 0 < pulse <= min(lim.output_max, -lim.lower)):
        raise ConfigError(
            "--pulse",
            pulse,
            f"must be > 0 and within the limits [{lim.lower:g}, {lim.output_max:g}]",
        )
    if not (math.isfinite(pulse_s) and 0 < pulse_s <= 5.0):
        raise ConfigError("--pulse-s", pulse_s, "must be > 0 and <= 5 s")
    t = cfg.timing.period_s
    drill_s = 10 * cfg.rig.watchdog_s + 0.1
    parts = [
        ("standstill", STANDSTILL_S, 0.0),
        ("positive", pulse_s, pulse),
        ("rest1", REST_S, 0.0),
        ("negative", pulse_s, -pulse),
        ("rest2", REST_S, 0.0),
        ("drill", drill_s, pulse),
    ]
    values, phases, i = [], {}, 0
    for name, dur, v in parts:
        n = max(1, round(dur / t))
        values.append(np.full(n, v))
        phases[name] = slice(i, i + n)
        i += n
    return np.concatenate(values), phases


def _drop_commands_in(loop, phases: dict[str, slice]) -> None:
    """The drill: no COMMAND leaves the daemon from the drill's first cycle while running."""
    from hil.daemon.cycle import State

    send = loop.rig.command
    start = phases["drill"].start
    sup = loop.supervisor
    dropped = []

    def command(n, cmd):
        if sup.state is State.RUNNING and n - sup.running_since >= start:
            dropped.append(n)
            return None
        return send(n, cmd)

    loop.rig.command = command
    loop.dropped_commands = dropped


def _check(name: str, ok: bool | None, measured: str, expected: str) -> dict:
    return {
        "check": name,
        "result": "pass" if ok else ("not checked" if ok is None else "fail"),
        "measured": measured,
        "expected": expected,
    }


def checks(cfg, run, phases, noise_max: float, watch: dict) -> list[dict]:
    """The four checks of a finished run."""
    c = run.cycles
    start = int(np.flatnonzero(c["state"] == "running")[0])
    count = c["count_unwrapped"].astype(float)

    def seg(name):  # table phase -> cycle indices (the command acts a cycle or two later)
        s = phases[name]
        return slice(start + s.start, min(start + s.stop + 2, count.size))

    def rate_change(name):  # counts per cycle at the pulse's end minus just before it
        s = seg(name)
        before = count[s.start] - count[max(s.start - RATE_CYCLES, 0)]
        end = count[s.stop - 1] - count[s.stop - 1 - RATE_CYCLES]
        return (end - before) / RATE_CYCLES

    d_pos, d_neg = rate_change("positive"), rate_change("negative")
    out = [
        _check(
            "sign",
            d_pos > 0 and d_neg < 0,
            f"count rate {d_pos:+.2f} /cycle on +pulse, {d_neg:+.2f} on -pulse",
            "rises on +, falls on -",
        )
    ]
    out.append(_counts_per_rev(cfg, run, start, seg("positive")))
    still = count[start + 5 : start + phases["standstill"].stop]
    p2p = float(still.max() - still.min()) if still.size else math.nan
    out.append(
        _check(
            "encoder noise",
            p2p <= noise_max,
            f"{p2p:.0f} counts p-p at standstill",
            f"<= {noise_max:g} counts",
        )
    )
    out.append(_watchdog(cfg, run, watch))
    return out


def _counts_per_rev(cfg, run, start: int, sl: slice) -> dict:
    want = cfg.encoder.counts_per_rev
    if not run.plant_states:
        return _check("counts/rev", None, "no reference revolution (real rig)", f"{want}")
    angles = np.array([s["motor_angle_rad"] for s in run.plant_states])
    count = run.cycles["count_unwrapped"].astype(float)
    seqs = run.cycles["seq"]
    i0, i1 = seqs[sl.start], seqs[min(sl.stop, len(seqs)) - 1]
    d_angle = angles[i1] - angles[i0]
    d_count = count[sl][-1] - count[sl][0]
    per_rev = (
        abs(d_count) * 2 * math.pi / abs(d_angle) / cfg.encoder.gear_ratio if d_angle else math.nan
    )
    ok = abs(per_rev - want) <= max(0.01 * want, 2 * 2 * math.pi / abs(d_angle or 1.0))
    return _check("counts/rev", ok, f"{per_rev:.0f}", f"{want} (+-1 %)")


def _watchdog(cfg, run, watch: dict) -> dict:
    reason = run.result.reason or ""
    bound = cfg.rig.watchdog_s + 2 * cfg.timing.period_s
    dropped = watch.get("dropped") or []
    if not dropped:
        return _check("watchdog", False, "the drill never ran", "trip on lost COMMAND")
    # the rig's EMCY command_timeout or the ENCODER's watchdog_tripped bit, whichever is first
    tripped = "watchdog_tripped" in reason or "command_timeout" in reason
    last_cmd = dropped[0] - 1
    end = int(run.result.last_seq)
    delay = (end - last_cmd) * cfg.timing.period_s
    zeroed = True
    if run.plant_states:
        zeroed = run.plant_states[min(end, len(run.plant_states) - 1)]["applied_input"] == 0.0
    ok = tripped and delay <= bound and zeroed
    what = f"{'tripped' if tripped else 'no trip'} {delay * 1e3:.0f} ms after the last COMMAND"
    return _check(
        "watchdog",
        ok,
        what + ("" if zeroed else ", input not zero"),
        f"<= {bound * 1e3:.0f} ms, input zero",
    )


def run(args: argparse.Namespace) -> int:
    wall0 = time.perf_counter()
    cfg = load_config(args.config)
    if not args.sim and not args.arm:
        raise ConfigError(
            "--arm", False, "commissioning a real rig needs the operator's --arm (or use --sim)"
        )
    rig_cfg = load_config(args.sim_rig) if args.sim_rig else None
    if rig_cfg is not None and not args.sim:
        raise ConfigError("--sim-rig", args.sim_rig, "needs --sim")
    if not (math.isfinite(args.noise_max_counts) and args.noise_max_counts >= 0):
        raise ConfigError("--noise-max-counts", args.noise_max_counts, "must be >= 0 and finite")
    pulse = args.pulse if args.pulse is not None else 0.2 * cfg.limits.output_max
    table, phases = pulse_table(cfg, pulse, args.pulse_s)
    sink = open_log(args, cfg, len(table) * cfg.timing.period_s + 1.0, "hil commission")
    watch: dict = {}

    def hook(loop):
        _drop_commands_in(loop, phases)
        watch["dropped"] = loop.dropped_commands

    try:
        result = _play(args, cfg, table, sink, rig_cfg, hook)
    finally:
        log = sink.close()
    table_out = checks(cfg, result, phases, args.noise_max_counts, watch)
    out = {
        "config": str(args.config),
        "mode": "sim" if args.sim else "rig",
        "sim_rig": args.sim_rig,
        "checks": table_out,
        "passed": all(c["result"] != "fail" for c in table_out),
        "state": result.result.state,
        "reason": result.result.reason,
        "log": None if log.path is None else str(log.path),
        "wall_s": time.perf_counter() - wall0,
    }
    _emit(out, args.json)
    return 0 if out["passed"] else 1


def _play(args, cfg, table, sink, rig_cfg, hook):
    from hil.commands.openloop import run_bus_table, run_sim_table
    from hil.mcapio import CONFIG, config_record

    sink.put(
        CONFIG,
        config_record(cfg, source=str(args.config)),
        0 if args.sim or args.lockstep else None,
    )
    if args.sim:
        return run_sim_table(cfg, table, sink, rig_cfg=rig_cfg, hook=hook)
    return run_bus_table(args, cfg, table, sink, hook=hook)


def _emit(out: dict, as_json: bool) -> None:
    if as_json:
        import json

        print(json.dumps(finite(out), indent=1, default=str, allow_nan=False))
        return
    print(f"hil commission: {out['config']} ({out['mode']}): {'PASS' if out['passed'] else 'FAIL'}")
    for c in out["checks"]:
        print(f"  {c['check']:<14} {c['result']:<12} {c['measured']}  (expected {c['expected']})")
    if out["log"]:
        print(f"  log {out['log']}")
    if not out["passed"]:
        print("hil commission: a check failed", file=sys.stderr)
