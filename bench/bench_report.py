"""`hil report` on a 10-minute 1 kHz log (issue 11 target: <= 20 s), against reading the log
alone, alternated in one run.

The log is one `hil sim --duration 600` run of configs/ma_hori_stable.yaml (600 000 cycles,
plant state and frames included), made once and cached outside the repository
($HIL_BENCH_CACHE, default ~/.cache/hil-fo/bench). Measured, one call = one whole pass:

- ``hil report`` as a user runs it (a subprocess: start-up, read, figures, page);
- the baseline: reading every message of the log (LogReader.messages, no JSON decode);
- the phases in this process: load_run (read + decode the report's topics), the figures
  (build + PNG), the page.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.harness import compare_runs, report

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "ma_hori_stable.yaml"
DURATION_S = 600
TARGET_S = 20.0
ROUNDS = int(os.environ.get("HIL_BENCH_ROUNDS", "3"))


def cached_log() -> Path:
    """The 10-minute log, made with `hil sim` the first time."""
    cache = Path(os.environ.get("HIL_BENCH_CACHE", Path.home() / ".cache" / "hil-fo" / "bench"))
    path = cache / f"report-{CONFIG.stem}-{DURATION_S}s.mcap"
    if path.is_file():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        argv = [sys.executable, "-m", "hil", "sim", str(CONFIG), "--duration", str(DURATION_S)]
        print(f"bench_report: making the {DURATION_S} s log once ({path})", flush=True)
        r = subprocess.run(
            [*argv, "--log-dir", tmp, "--json"], capture_output=True, text=True, check=True
        )
        shutil.move(json.loads(r.stdout)["log"], path)
    return path


def main() -> None:
    from hil.mcapio.reader import LogReader
    from hil.replay import fastread
    from hil.replay.window import open_run
    from hil.report.data import REPORT_TOPICS, load_run
    from hil.report.figures import build_figures
    from hil.report.html import render_page

    log = cached_log()
    out = Path(tempfile.mkdtemp(prefix="bench-report-"))
    argv = [sys.executable, "-m", "hil", "report", str(log), "--out", str(out)]

    cpu: list[float] = []

    def cli() -> None:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(argv, capture_output=True, check=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)

    def read_all() -> None:
        for _ in LogReader(log).messages():
            pass

    whole = compare_runs(
        "hil report (subprocess)", cli, "LogReader: read every message", read_all, rounds=ROUNDS
    )
    f0 = time.perf_counter()
    for _ in fastread.messages(open_run(log), REPORT_TOPICS):
        pass
    f1 = time.perf_counter()
    t0 = time.perf_counter()
    run = load_run(log)
    t1 = time.perf_counter()
    figs = build_figures([run])
    pngs = [(f.title, f.caption, f.png()) for f in figs]
    t2 = time.perf_counter()
    render_page("bench", [], pngs, [])
    t3 = time.perf_counter()
    median_s = whole.case.median_us / 1e6
    whole.extra = {
        "log": f"{log.name}: {log.stat().st_size / 1e6:.1f} MB, {run.seq.size} cycles",
        "phases (one pass, s)": f"load_run {t1 - t0:.2f} (of which reading the report's "
        f"topics, hil/replay/fastread.py, {f1 - f0:.2f}), figures {t2 - t1:.2f}, page {t3 - t2:.2f}",
        "hil report CPU time (user + sys, s)": f"median {sorted(cpu)[len(cpu) // 2]:.1f}",
        "load average at the end": " ".join(f"{x:.1f}" for x in os.getloadavg()),
        "target": f"<= {TARGET_S:g} s: {'met' if median_s <= TARGET_S else 'NOT met'} "
        f"(median {median_s:.1f} s)",
    }
    report("report", [whole])
    shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
