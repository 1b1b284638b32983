"""The one benchmark harness: a case and its baseline, alternated in one process run.

Alternating rounds (case, baseline, case, baseline, ...) spreads the noise of a shared
2-core machine over both, so their ratio means more than either absolute figure.
Results print as a table with min / median / p99 / max per call and the ratio of medians,
plus the machine they ran on, and can be appended as JSON lines to ``bench/results/``.
"""

from __future__ import annotations

import json
import os
import platform
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

RESULTS_DIR = Path(__file__).resolve().parent / "results"


@dataclass
class Stats:
    """Per-call times in microseconds."""

    name: str
    n: int
    min_us: float
    median_us: float
    p99_us: float
    max_us: float

    @classmethod
    def from_ns(cls, name: str, samples_ns: np.ndarray) -> Stats:
        us = np.asarray(samples_ns, dtype=float) / 1e3
        return cls(
            name,
            int(us.size),
            float(us.min()),
            float(np.median(us)),
            float(np.percentile(us, 99)),
            float(us.max()),
        )


@dataclass
class Comparison:
    case: Stats
    baseline: Stats
    extra: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float:
        """case median / baseline median (< 1: the case is faster)."""
        return (
            self.case.median_us / self.baseline.median_us
            if self.baseline.median_us
            else float("nan")
        )


def _time_calls(fn: Callable[[], object], n: int, out: list[int]) -> None:
    clock = time.perf_counter_ns
    for _ in range(n):
        t0 = clock()
        fn()
        out.append(clock() - t0)


def compare(
    name: str,
    case: Callable[[], object],
    baseline_name: str,
    baseline: Callable[[], object],
    *,
    calls_per_round: int = 1000,
    rounds: int = 10,
    warmup: int = 100,
) -> Comparison:
    """Time ``case`` and ``baseline`` per call, alternating rounds in this process."""
    for _ in range(warmup):
        case()
        baseline()
    a: list[int] = []
    b: list[int] = []
    for _ in range(rounds):
        _time_calls(case, calls_per_round, a)
        _time_calls(baseline, calls_per_round, b)
    return Comparison(Stats.from_ns(name, np.array(a)), Stats.from_ns(baseline_name, np.array(b)))


def compare_runs(
    name: str,
    case: Callable[[], object],
    baseline_name: str,
    baseline: Callable[[], object],
    *,
    rounds: int = 5,
) -> Comparison:
    """Like :func:`compare` for whole runs (one call = one measured sample), e.g. a simulation."""
    a: list[int] = []
    b: list[int] = []
    for _ in range(rounds):
        _time_calls(case, 1, a)
        _time_calls(baseline, 1, b)
    return Comparison(Stats.from_ns(name, np.array(a)), Stats.from_ns(baseline_name, np.array(b)))


def _blas() -> str:
    try:
        from threadpoolctl import threadpool_info

        info = [
            f"{d.get('internal_api')} {d.get('version')} ({d.get('architecture', '?')})"
            for d in threadpool_info()
            if d.get("user_api") == "blas"
        ]
        if info:
            return "; ".join(info)
    except Exception:
        pass
    try:
        cfg = np.show_config(mode="dicts")  # numpy >= 1.25
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        return f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except Exception:
        return "unknown"


def vcan_kind() -> str:
    """'native' if this kernel has vcan0 up, 'vm' inside the project's test VM, else 'none'."""
    if os.environ.get("HIL_IN_VM"):
        return "vm"
    return "native" if Path("/sys/class/net/vcan0").exists() else "none"


def machine() -> dict:
    """The facts a reader needs to weigh the figures."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "host": socket.gethostname(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "kernel": platform.release(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "blas": _blas(),
        "vcan": vcan_kind(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def format_machine(info: dict | None = None) -> str:
    info = info or machine()
    return (
        f"machine: {info['cpu']}, {info['cores']} cores, kernel {info['kernel']}, Python {info['python']}, "
        f"numpy {info['numpy']} ({info['blas']}), vcan: {info['vcan']}"
    )


def format_table(comparisons: list[Comparison], unit: str = "us") -> str:
    """One row per measurement: case and baseline side by side, and the ratio of medians."""
    head = f"{'benchmark':<44} {'n':>7} {'min':>10} {'median':>10} {'p99':>10} {'max':>10}  ratio"
    lines = [head, "-" * len(head)]
    for c in comparisons:
        for s, ratio in ((c.case, f"{c.ratio:6.3f}"), (c.baseline, "  base")):
            lines.append(
                f"{s.name:<44} {s.n:>7} {s.min_us:>10.2f} {s.median_us:>10.2f} {s.p99_us:>10.2f} {s.max_us:>10.2f}  {ratio}"
            )
        for k, v in c.extra.items():
            lines.append(f"    {k}: {v}")
    lines.append(f"(times per call in {unit}; ratio = case median / baseline median)")
    return "\n".join(lines)


def report(suite: str, comparisons: list[Comparison], save: bool = True) -> str:
    """Print the table with the machine line; append JSON lines to bench/results/<suite>.jsonl."""
    info = machine()
    text = f"== {suite} ==\n{format_machine(info)}\n{format_table(comparisons)}"
    print(text, flush=True)
    if save:
        RESULTS_DIR.mkdir(exist_ok=True)
        with open(RESULTS_DIR / f"{suite}.jsonl", "a", encoding="utf-8") as fh:
            for c in comparisons:
                fh.write(
                    json.dumps(
                        {
                            "suite": suite,
                            "machine": info,
                            "case": asdict(c.case),
                            "baseline": asdict(c.baseline),
                            "ratio": c.ratio,
                            "extra": c.extra,
                        }
                    )
                    + "\n"
                )
    return text
