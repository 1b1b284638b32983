"""`hil sweep` throughput: points per second of the default config (2.5 s each, no log).

Case: :func:`hil.sweep.run_points` (a process pool, workers import once, points in
chunks). Baseline, in the same run: a process per point (`python -m hil sim CONFIG
--no-log --json`, as many at once as there are workers), the way a shell loop would do it.
Both run the same points (``controller.kp`` spread around the default's 0.5); the 1 000-point
target (<= 60 s on 2 cores) is extrapolated from the measured rate unless ``--points 1000``.

    python -m bench.bench_sweep [--points N] [--baseline-points N] [--workers N]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import yaml

from bench.harness import format_machine
from hil.sweep import RunOptions, base_mapping, run_points
from hil.sweep.evaluate import with_overrides
from hil.sweep.runner import default_workers

TARGET_POINTS, TARGET_S = 1000, 60.0


def _points(n: int) -> list[dict]:
    return [{"controller.kp": 0.4 + 0.2 * i / max(1, n - 1)} for i in range(n)]


def sweep_rate(n: int, workers: int) -> tuple[float, float]:
    _, base = base_mapping("ma_hori_stable")
    t0 = time.perf_counter()
    rows = run_points(base, _points(n), RunOptions(None, ("overshoot_pct", "iae")), workers=workers)
    wall = time.perf_counter() - t0
    bad = [r for r in rows if r["error"]]
    if bad:
        raise SystemExit(f"bench_sweep: {len(bad)} points failed: {bad[0]['error']}")
    return n / wall, wall


def process_per_point_rate(n: int, workers: int) -> tuple[float, float]:
    _, base = base_mapping("ma_hori_stable")
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for i, p in enumerate(_points(n)):
            f = Path(tmp) / f"p{i}.yaml"
            f.write_text(yaml.safe_dump(with_overrides(base, p)))
            files.append(f)

        def one(f: Path) -> None:
            subprocess.run(
                [sys.executable, "-m", "hil", "sim", str(f), "--no-log", "--json", "-q"],
                check=True,
                capture_output=True,
            )

        t0 = time.perf_counter()
        with ThreadPoolExecutor(workers) as ex:
            list(ex.map(one, files))
        wall = time.perf_counter() - t0
    return n / wall, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--baseline-points", type=int, default=16)
    ap.add_argument("--workers", type=int, default=default_workers())
    args = ap.parse_args(argv)
    print(format_machine())
    base_rate, base_wall = process_per_point_rate(args.baseline_points, args.workers)
    rate, wall = sweep_rate(args.points, args.workers)
    print(
        f"workers {args.workers}; default config ma_hori_stable, 2.5 s simulated per point, no log"
    )
    print(
        f"  process per point: {args.baseline_points} points in {base_wall:.1f} s = {base_rate:.2f} points/s"
    )
    print(f"  hil sweep (pool, chunks): {args.points} points in {wall:.1f} s = {rate:.2f} points/s")
    print(f"  ratio {rate / base_rate:.2f}x")
    est = TARGET_POINTS / rate
    verdict = "meets" if est <= TARGET_S else "misses"
    print(
        f"  {TARGET_POINTS} points: {est:.0f} s at this rate ({verdict} the {TARGET_S:.0f} s target)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
