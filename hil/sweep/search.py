"""`hil design search`: controller parameters searched on the sampled loop, on `hil sweep`'s
machinery.

Every candidate (a seeded Latin-hypercube draw over the stated ranges, the base config's
own values first) gets the model's margins (:mod:`hil.sweep.margins`: phase and gain
margin, Ms, closed-loop eigenvalues of the linearised sampled loop) and a time-domain run
through the `hil sim` path (real controller code, plant with backlash, period, delay,
encoder quantisation, saturation), reduced to the sweep's metrics. A candidate is feasible
when it meets every stated constraint; feasible candidates rank by the objective (IAE by
default, smaller first), the others after them by how far they miss.

Python API::

    search(config, space, constraints, *, samples=32, seed=0, top=5, duration_s=None,
           objective="iae", rounds=1, workers=None, scheduler=None, on_progress=None)
           -> list[Candidate]

``rounds``: after the first draw, each round draws ``samples // 2`` more candidates in a box
around the best so far, :data:`REFINE_SHRINK` (0.3, 0.09, ...) of each range wide.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from hil.schema import ConfigError
from hil.sweep.spec import MARGIN_METRICS, METRICS

#: constraint name -> (the value it bounds, "min" or "max")
CONSTRAINTS: dict[str, tuple[str, str]] = {
    "phase_margin_deg": ("phase_margin_deg", "min"),
    "gain_margin_db": ("gain_margin_db", "min"),
    "ms": ("ms", "max"),
    "overshoot_pct": ("overshoot_pct", "max"),
    "settling_5pct_s": ("settling_5pct_s", "max"),
    "settling_2pct_s": ("settling_2pct_s", "max"),
    "ripple_pp_rad_s": ("ripple_pp_rad_s", "max"),
    "steady_state_error": ("steady_state_error", "max"),
    "saturation_share": ("saturation_share", "max"),
    "spectral_radius": ("spectral_radius", "max"),
}
#: each refinement round searches a box this fraction (per round) of the ranges, around the best
REFINE_SHRINK = 0.3
TIME_METRICS = ("overshoot_pct", "settling_5pct_s", "settling_2pct_s", "ripple_pp_rad_s", "iae")


@dataclass
class Candidate:
    params: dict
    metrics: dict = field(default_factory=dict)  #: time-domain metrics and the margins
    violations: list[str] = field(default_factory=list)
    error: str | None = None
    is_base: bool = False

    @property
    def feasible(self) -> bool:
        return self.error is None and not self.violations

    def as_dict(self) -> dict:
        return {**asdict(self), "feasible": self.feasible}


def check_constraints(constraints: Mapping[str, float]) -> dict[str, float]:
    for k, v in constraints.items():
        if k not in CONSTRAINTS:
            raise ConfigError("constraint", k, f"unknown (allowed: {', '.join(CONSTRAINTS)})")
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise ConfigError(f"constraint {k}", v, "must be a finite number")
    return dict(constraints)


def check_space(space: Mapping[str, tuple[float, float]], base: dict) -> dict:
    from hil.sweep.evaluate import check_paths

    if not space:
        raise ConfigError(
            "--param", None, "name at least one parameter range, e.g. controller.kp=0.1:1"
        )
    out = {}
    for path, rng in space.items():
        lo, hi = (float(x) for x in rng)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ConfigError(f"--param {path}", list(rng), "needs finite lo <= hi")
        out[path] = (lo, hi)
    check_paths(base, list(out))
    return out


def latin_hypercube(space: dict, samples: int, seed: int) -> list[dict]:
    """``samples`` points, one in each of ``samples`` equal strata per parameter (seeded)."""
    rng = np.random.default_rng(seed)
    pts: list[dict] = [{} for _ in range(samples)]
    for path, (lo, hi) in space.items():
        u = (rng.permutation(samples) + rng.uniform(size=samples)) / samples
        for p, x in zip(pts, lo + u * (hi - lo), strict=True):
            p[path] = int(round(x)) if path.endswith("memory_length") else float(x)
    return pts


def _violations(values: dict, constraints: dict) -> list[str]:
    out = []
    for name, bound in constraints.items():
        key, kind = CONSTRAINTS[name]
        v = values.get(key)
        if v is None or (kind == "min" and not v >= bound) or (kind == "max" and not v <= bound):
            out.append(f"{name} = {v} ({'>=' if kind == 'min' else '<='} {bound:g})")
    return out


def search(
    config,
    space: Mapping[str, tuple[float, float]],
    constraints: Mapping[str, float],
    *,
    samples: int = 32,
    seed: int = 0,
    top: int = 5,
    duration_s: float | None = None,
    objective: str = "iae",
    rounds: int = 1,
    workers: int | None = None,
    scheduler=None,
    on_progress=None,
) -> list[Candidate]:
    """The ``top`` best candidates (feasible first, by ``objective``), the base config's own
    values among those evaluated (flagged ``is_base``), so "none better exists in the
    ranges" shows as the base ranking first."""
    from hil.sweep import base_mapping
    from hil.sweep.runner import RunOptions

    if objective not in METRICS:
        raise ConfigError("--objective", objective, f"must be one of {', '.join(METRICS)}")
    _, base = base_mapping(str(config))
    space = check_space(space, base)
    constraints = check_constraints(constraints)
    named = [k for k in constraints if k in METRICS]
    metrics = tuple(dict.fromkeys((*TIME_METRICS, *MARGIN_METRICS, objective, *named)))
    run = functools.partial(
        _evaluate,
        base,
        RunOptions(duration_s, metrics),
        constraints,
        workers=workers,
        scheduler=scheduler,
        on_progress=on_progress,
    )
    points = [_own_values(base, space), *latin_hypercube(space, samples, seed)]
    cands = run(points, first_is_base=True)
    for r in range(rounds):
        best = min(cands, key=_rank(objective))
        box = _shrunk(space, best.params, REFINE_SHRINK ** (r + 1))
        cands += run(latin_hypercube(box, max(2, samples // 2), seed + 1 + r))
    cands.sort(key=_rank(objective))
    return cands[:top]


def _own_values(base: dict, space: dict) -> dict:
    own = {}
    for path in space:
        node = base
        for p in path.split("."):
            node = node[p]
        own[path] = node
    return own


def _shrunk(space: dict, centre: dict, fraction: float) -> dict:
    """A box ``fraction`` of each range wide around ``centre``, clipped to the range."""
    out = {}
    for path, (lo, hi) in space.items():
        half = 0.5 * fraction * (hi - lo)
        c = min(max(float(centre[path]), lo), hi)
        out[path] = (max(lo, c - half), min(hi, c + half))
    return out


def _evaluate(base, opts, constraints, points, *, first_is_base=False, **run_kw) -> list:
    from hil.sweep.runner import run_points

    cands = []
    for row in run_points(base, points, opts, **run_kw):
        metrics = {m: row.get(m) for m in opts.metrics}
        if "margins_error" in row:
            metrics["margins_error"] = row["margins_error"]
        c = Candidate(row["params"], metrics, is_base=first_is_base and row["index"] == 0)
        c.error = row["error"]
        if c.error is None:
            c.violations = _violations(c.metrics, constraints)
        cands.append(c)
    return cands


def _rank(objective: str):
    """Feasible first, then by the number of constraints missed, then by the objective."""

    def key(c: Candidate):
        obj = c.metrics.get(objective)
        return (c.error is not None, len(c.violations), np.inf if obj is None else obj)

    return key
