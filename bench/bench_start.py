"""Start-up: ``hil sim --duration 0.01 --no-log`` as a whole process, warm (5 starts).

Baseline: the bare interpreter (``python -c pass``), alternated with the case start by
start, so the ratio says how much the command adds to Python's own start. Also prints
which imports cost most (``-X importtime``, cumulative, top 8).
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from bench.harness import Comparison, Stats, report

STARTS = 5
HIL_SIM = [sys.executable, "-m", "hil", "sim", "--duration", "0.01", "--no-log", "-q"]
BARE = [sys.executable, "-c", "pass"]


def _wall_ns(argv: list[str]) -> int:
    t0 = time.perf_counter_ns()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter_ns() - t0


def _top_imports(n: int = 8) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-X", "importtime", *HIL_SIM[1:]],
        capture_output=True,
        text=True,
        check=True,
    ).stderr
    rows = []
    for line in out.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = line[len("import time:") :].split("|")
        if len(name) - len(name.lstrip()) == 1:  # top-level imports only (indent = nesting)
            rows.append((int(cumulative), name.strip()))
    return [f"{us / 1e3:.0f} ms {name}" for us, name in sorted(rows, reverse=True)[:n]]


def main() -> None:
    _wall_ns(HIL_SIM)  # warm the page cache and the .pyc files
    case, base = [], []
    for _ in range(STARTS):
        case.append(_wall_ns(HIL_SIM))
        base.append(_wall_ns(BARE))
    comparison = Comparison(
        Stats.from_ns("hil sim --duration 0.01 --no-log (process)", np.array(case)),
        Stats.from_ns("python -c pass (process)", np.array(base)),
        {"top imports (cumulative)": "; ".join(_top_imports())},
    )
    report("start", [comparison])


if __name__ == "__main__":
    main()
