"""Start-up: ``hil sim --duration 0.01 --no-log`` as a whole process, warm (5 starts).

Baseline: the bare interpreter (``python -c pass``), alternated with the case start by
start, so the ratio says how much the command adds to Python's own start. Also prints the
CPU time (user + system) of the case's starts, steadier than wall time on a loaded machine,
and which imports cost most (``-X importtime``, cumulative, top 8).

Warm means the ``.pyc`` files exist, as in an installed wheel: the children run without
``PYTHONDONTWRITEBYTECODE`` (which some shells and CI set), so the first start writes them.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time

import numpy as np

from bench.harness import Comparison, Stats, report

STARTS = 5
HIL_SIM = [sys.executable, "-m", "hil", "sim", "--duration", "0.01", "--no-log", "-q"]
BARE = [sys.executable, "-c", "pass"]
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def _children_cpu_s() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _wall_ns(argv: list[str], cpu: list[float] | None = None) -> int:
    cpu0 = _children_cpu_s()
    t0 = time.perf_counter_ns()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=ENV)
    wall = time.perf_counter_ns() - t0
    if cpu is not None:
        cpu.append(_children_cpu_s() - cpu0)
    return wall


def _top_imports(n: int = 8) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-X", "importtime", *HIL_SIM[1:]],
        capture_output=True,
        text=True,
        check=True,
        env=ENV,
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
    case, base, cpu = [], [], []
    for _ in range(STARTS):
        case.append(_wall_ns(HIL_SIM, cpu))
        base.append(_wall_ns(BARE))
    comparison = Comparison(
        Stats.from_ns("hil sim --duration 0.01 --no-log (process)", np.array(case)),
        Stats.from_ns("python -c pass (process)", np.array(base)),
        {
            "CPU s per start (user + system), median": f"{np.median(cpu):.3f}",
            "load average (1, 5, 15 min)": " ".join(f"{x:.2f}" for x in os.getloadavg()),
            "top imports (cumulative)": "; ".join(_top_imports()),
        },
    )
    report("start", [comparison])


if __name__ == "__main__":
    main()
