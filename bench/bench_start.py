"""Start-up: ``hil sim --duration 0.01 --no-log`` as a whole process, warm (5 starts).

Three commands alternated start by start, so load on the shared machine falls on all of
them alike: this tree's ``hil sim``; the same command from the ``main`` branch (``git
archive main`` unpacked in a temporary folder first on ``PYTHONPATH``, same interpreter and
packages: the baseline "today's main"), and the bare interpreter (``python -c pass``: how
much the command adds to Python's own start). Also the CPU time (user + system) per start,
steadier than wall time on a loaded machine, and which imports cost most (``-X importtime``,
cumulative, top 8). Target (issue 12): the median of 5 warm starts <= 0.5 s.

Warm means the ``.pyc`` files exist, as in an installed wheel: the children run without
``PYTHONDONTWRITEBYTECODE`` (which some shells and CI set), so the first start writes them.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import Comparison, Stats, report

STARTS = 5
ROOT = Path(__file__).resolve().parent.parent
SIM_ARGS = ["-m", "hil", "sim", "--duration", "0.01", "--no-log", "-q"]
HIL_SIM = [sys.executable, *SIM_ARGS]
BARE = [sys.executable, "-c", "pass"]
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def _children_cpu_s() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _wall_ns(argv: list[str], cpu: list[float] | None = None, **kw) -> int:
    cpu0 = _children_cpu_s()
    t0 = time.perf_counter_ns()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, **({"env": ENV} | kw))
    wall = time.perf_counter_ns() - t0
    if cpu is not None:
        cpu.append(_children_cpu_s() - cpu0)
    return wall


def _top_imports(n: int = 8) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-X", "importtime", *SIM_ARGS],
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


def _main_tree(into: Path) -> dict | None:
    """``main`` unpacked into ``into``; the kwargs that run a command from it (None: no main)."""
    try:
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", "main"], capture_output=True, check=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    env = dict(ENV, PYTHONPATH=str(into))
    return {"env": env, "cwd": str(into)}


def _stats(name: str, walls: list[int]) -> Stats:
    return Stats.from_ns(name, np.array(walls))


def main() -> list[Comparison]:
    with tempfile.TemporaryDirectory(prefix="bench_start_main_") as d:
        main_kw = _main_tree(Path(d))
        _wall_ns(HIL_SIM)  # warm the page cache and the .pyc files
        if main_kw is not None:
            _wall_ns(HIL_SIM, **main_kw)
        case, base, old, cpu, old_cpu = [], [], [], [], []
        for _ in range(STARTS):
            case.append(_wall_ns(HIL_SIM, cpu))
            if main_kw is not None:
                old.append(_wall_ns(HIL_SIM, old_cpu, **main_kw))
            base.append(_wall_ns(BARE))
    name = "hil sim --duration 0.01 --no-log (process)"
    comps = [
        Comparison(
            _stats(name, case),
            _stats("python -c pass (process)", base),
            {
                "CPU s per start (user + system), median": f"{np.median(cpu):.3f}",
                "target: median <= 0.5 s": "met" if np.median(case) <= 0.5e9 else "not met",
                "load average (1, 5, 15 min)": " ".join(f"{x:.2f}" for x in os.getloadavg()),
                "top imports (cumulative)": "; ".join(_top_imports()),
            },
        )
    ]
    if old:
        comps.append(
            Comparison(
                _stats(name + ", this tree", case),
                _stats("the same command, main (git archive main)", old),
                {"CPU s per start, median: this tree; main": f"{np.median(cpu):.3f}; {np.median(old_cpu):.3f}"},
            )
        )  # fmt: skip
    report("start", comps)
    return comps


if __name__ == "__main__":
    main()
