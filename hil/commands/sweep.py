"""`hil sweep SPEC`: a grid or seeded random set of configs through the `hil sim` path, in
parallel (a local process pool, or a Dask cluster with --scheduler)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil.schema import ConfigError

HELP = "run a grid or random set of configs through the hil sim path, in parallel"
DESCRIPTION = """\
Run every point of SPEC (a small YAML: base config, parameters as config key paths with a
list, a range or a seeded random draw, grid or random mode, run duration, metrics; see
docs/sweep.md) through the `hil sim` path: lockstep, in-process rig, no log. Each point's
config is validated as `hil config check` does; a bad point is an error row, a bad SPEC or
base config exits 2 before any run. Points go to worker processes in chunks (each worker
imports once and runs many points); --scheduler runs the same chunks on a Dask distributed
cluster (the `sweep` extra). Prints a table (or --json); --csv and --figure write files.
Exit status: 0 when every point ran, 1 when some point failed (its row says why), 2 for a
bad SPEC, base config or option."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="sweep SPEC (YAML)")
    parser.add_argument(
        "--workers", type=int, metavar="N", help="local worker processes (default: the CPUs)"
    )
    parser.add_argument(
        "--chunk", type=int, metavar="N", help="points per task (default: about 4 tasks per worker)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a Dask distributed scheduler, e.g. tcp://127.0.0.1:8786",
    )
    parser.add_argument("--json", action="store_true", help="print the rows as strict JSON")
    parser.add_argument("--csv", metavar="FILE", help="also write the rows as CSV")
    parser.add_argument(
        "--figure", metavar="FILE", help="also write a figure (PNG; the report extra)"
    )
    parser.add_argument(
        "--progress-every",
        type=int,
        default=10,
        metavar="N",
        help="a progress line every N points (default 10)",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines")


def progress_printer(every: int, quiet: bool):
    """A line on stderr every ``every`` points and at the end: done/total, rate, ETA."""
    t0 = time.monotonic()
    last = [0]

    def show(done: int, total: int) -> None:
        if quiet or (done - last[0] < every and done != total):
            return
        last[0] = done
        el = time.monotonic() - t0
        rate = done / el if el > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else float("nan")
        print(
            f"hil sweep: {done}/{total} points, {el:.0f} s, {rate:.2f} points/s, ETA {eta:.0f} s",
            file=sys.stderr,
        )

    return show


def _check_options(args) -> None:
    for name in ("workers", "chunk", "progress_every"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ConfigError(f"--{name.replace('_', '-')}", v, "must be >= 1")
    if args.figure:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ConfigError(
                "--figure", args.figure, "needs matplotlib: pip install 'hil-fo[report]'"
            ) from None


def run(args: argparse.Namespace) -> int:
    from hil.commands.common import finite
    from hil.sweep import checked_base, load_spec, run_sweep
    from hil.sweep.output import figure, table, write_csv

    _check_options(args)
    spec = load_spec(args.spec)
    spec_dir = Path(args.spec).parent
    checked_base(spec, spec_dir)  # a bad base config exits 2 before any run
    res = run_sweep(
        spec,
        spec_dir=spec_dir,
        workers=args.workers,
        chunk=args.chunk,
        scheduler=args.scheduler,
        on_progress=progress_printer(args.progress_every, args.quiet),
    )
    if args.csv:
        write_csv(args.csv, res.rows, spec.metrics)
    if args.figure:
        figure(res.rows, spec.metrics, args.figure)
    if args.json:
        out = {
            "spec": str(args.spec),
            "base": res.base_path,
            "wall_s": res.wall_s,
            "rows": res.rows,
        }
        print(json.dumps(finite(out), indent=1, allow_nan=False))
    else:
        print(table(res.rows, spec.metrics))
        n = len(res.rows)
        print(
            f"# {n} points in {res.wall_s:.1f} s ({n / res.wall_s:.2f} points/s), {res.failed} failed",
            file=sys.stderr,
        )
    return 1 if res.failed else 0
