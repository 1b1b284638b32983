"""The daemon loop's cost and the realtime loop's wake-up jitter.

1. ``hil sim`` cycle cost (wake-to-COMMAND per cycle: the loop, the codecs, python-can's
   virtual bus, the emulator and the plant answering inside ``send``) with the MCAP sink
   (writer process) against a NullSink baseline, alternated run by run; the real-time factor
   is simulated seconds per wall second of the loop.
2. Wake-up lateness of an absolute-deadline 1 kHz loop on CLOCK_MONOTONIC: hil.daemon.timing's
   sleep-then-spin against plain ``time.sleep`` to the same deadlines, alternated in rounds,
   with the daemon's timer slack (timing.realtime.timer_slack_ns) applied, and once more with
   plain sleep at the kernel's default 50 us slack.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import Comparison, Stats, report
from hil.config import RealtimeConfig, load_config
from hil.daemon.inprocess_rig import run_sim
from hil.daemon.timing import apply_realtime, sleep_until_ns, timer_slack_ns
from hil.mcapio import open_sink

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ("ma_hori_stable", "dulf_dc_motor")
SIM_S = 1.0
ROUNDS = 3


def _sim(cfg, log_dir: str | None) -> tuple[np.ndarray, float]:
    sink = open_sink(log_dir, cfg.logging, run_name="bench") if log_dir else None
    try:
        res = run_sim(cfg, sink, duration_s=SIM_S).result
    finally:
        if sink is not None:
            sink.close()
    return np.frombuffer(
        res.cycle_us, dtype=np.float64
    ).copy(), res.cycles * cfg.timing.period_s / res.wall_s


def sim_cost() -> list[Comparison]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in CONFIGS:
            cfg = load_config(ROOT / "configs" / f"{name}.yaml")
            _sim(cfg, None)  # warm-up (imports, caches)
            logged, null, rtf_l, rtf_n = [], [], [], []
            for _ in range(ROUNDS):
                c, r = _sim(cfg, tmp)
                logged.append(c)
                rtf_l.append(r)
                c, r = _sim(cfg, None)
                null.append(c)
                rtf_n.append(r)
            comp = Comparison(
                Stats.from_ns(f"sim {name}: cycle, MCAP sink", np.concatenate(logged) * 1e3),
                Stats.from_ns(f"sim {name}: cycle, NullSink", np.concatenate(null) * 1e3),
                extra={
                    "real_time_factor_mcap": round(float(np.median(rtf_l)), 2),
                    "real_time_factor_null": round(float(np.median(rtf_n)), 2),
                    "simulated_s_per_run": SIM_S,
                    "runs": ROUNDS,
                },
            )
            out.append(comp)
    return out


def _lateness(n: int, period_ns: int, spin_ns: int | None) -> np.ndarray:
    lat = np.empty(n)
    t0 = time.monotonic_ns() + period_ns
    for i in range(n):
        d = t0 + i * period_ns
        if spin_ns is None:
            rest = d - time.monotonic_ns()
            if rest > 0:
                time.sleep(rest * 1e-9)
            woke = time.monotonic_ns()
        else:
            woke = sleep_until_ns(d, spin_ns)
        lat[i] = woke - d
    return lat


def jitter() -> list[Comparison]:
    period = 1_000_000
    n, rounds = 1000, 6
    old_slack = timer_slack_ns()
    default_plain = _lateness(2000, period, None)  # the process's slack as started
    rep = apply_realtime(RealtimeConfig())
    case, base = [], []
    for _ in range(rounds):
        case.append(_lateness(n, period, 60_000))
        base.append(_lateness(n, period, None))
    if old_slack is not None:
        apply_realtime(RealtimeConfig(timer_slack_ns=old_slack))
    extra = {
        "period_us": period / 1e3,
        "applied": rep.applied,
        "warnings": rep.warnings,
        "timer_slack_before_ns": old_slack,
        "plain_sleep_default_slack_median_us": round(float(np.median(default_plain)) / 1e3, 1),
        "plain_sleep_default_slack_p99_us": round(float(np.percentile(default_plain, 99)) / 1e3, 1),
    }
    return [
        Comparison(
            Stats.from_ns("wake lateness: sleep + 60 us spin", np.concatenate(case)),
            Stats.from_ns("wake lateness: plain time.sleep", np.concatenate(base)),
            extra=extra,
        )
    ]


def main() -> None:
    report("loop", sim_cost() + jitter())


if __name__ == "__main__":
    main()
