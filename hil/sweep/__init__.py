"""`hil sweep`: many configs through the `hil sim` path in parallel, and what `hil design
search` runs on. Public face:

- :func:`load_spec(path) -> SweepSpec` and :func:`parse_spec(data) -> SweepSpec` (spec.py);
- :func:`run_sweep(spec, *, spec_dir=None, workers=None, chunk=None, scheduler=None,
  on_progress=None) -> SweepResult`;
- :func:`run_points(base, points, opts, ...)` (runner.py): the machinery under both.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hil.sweep.runner import RunOptions, run_points
from hil.sweep.spec import METRICS, SweepSpec, parse_spec

__all__ = [
    "METRICS",
    "RunOptions",
    "SweepResult",
    "SweepSpec",
    "base_mapping",
    "checked_base",
    "load_spec",
    "parse_spec",
    "run_points",
    "run_sweep",
]


@dataclass
class SweepResult:
    spec: SweepSpec
    base_path: str
    rows: list[dict]
    wall_s: float

    @property
    def failed(self) -> int:
        return sum(1 for r in self.rows if r["error"])


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a SPEC file (ConfigError naming the file and spec.<key>)."""
    from hil.config import _read_bounded, load_yaml
    from hil.schema import ConfigError

    try:
        return parse_spec(load_yaml(_read_bounded(Path(path))))
    except ConfigError as exc:
        raise exc.with_file(str(path)) from None


def base_mapping(base: str, spec_dir: str | Path | None = None) -> tuple[str, dict]:
    """The base config (a path relative to the SPEC's folder, or a shipped name), validated
    whole, as a plain mapping: (its path, the mapping)."""
    from hil.config import config_to_dict, load_config, shipped_config_path

    path = Path(base)
    if spec_dir is not None and not path.is_absolute() and (Path(spec_dir) / path).exists():
        path = Path(spec_dir) / path
    path = shipped_config_path(path)
    return str(path), config_to_dict(load_config(path))


def checked_base(spec: SweepSpec, spec_dir: str | Path | None = None) -> tuple[str, dict]:
    """:func:`base_mapping` with every swept key path checked against it (ConfigError)."""
    from hil.sweep.evaluate import check_paths

    path, base = base_mapping(spec.base, spec_dir)
    check_paths(base, [a.path for a in spec.axes])
    return path, base


def run_sweep(
    spec: SweepSpec,
    *,
    spec_dir: str | Path | None = None,
    workers: int | None = None,
    chunk: int | None = None,
    scheduler=None,
    on_progress=None,
) -> SweepResult:
    """Every point of ``spec`` through the `hil sim` path; rows in point order."""
    import time

    wall0 = time.perf_counter()
    base_path, base = checked_base(spec, spec_dir)
    opts = RunOptions(spec.duration_s, spec.metrics, spec.true_speed)
    rows = run_points(
        base,
        spec.points(),
        opts,
        workers=workers,
        chunk=chunk,
        scheduler=scheduler,
        on_progress=on_progress,
    )
    return SweepResult(spec, base_path, rows, time.perf_counter() - wall0)
