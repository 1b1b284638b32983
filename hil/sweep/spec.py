"""A sweep SPEC (small YAML) and the points it names; pure (the file is read by the caller).

    base: ma_hori_stable           # a config file (relative to the SPEC) or a shipped name
    mode: grid                     # grid (every combination) or random (seeded draws)
    samples: 200                   # random mode: how many points
    seed: 0                        # random mode: the draw's seed (same seed, same points)
    duration_s: 2.5                # run length of every point (default: the base's)
    speed: true                    # metrics of the true plant speed or the measured one
    metrics: [overshoot_pct, settling_5pct_s, iae]
    parameters:                    # config key paths
      controller.kp: [0.3, 0.5, 0.7]                          # a list of values
      controller.ki: {from: 20, to: 120, num: 6}              # a range (num points; scale: log)
      controller.k:  {from: 0.2, to: 1.0}                     # random mode: a uniform draw

In grid mode every parameter needs a list or a range with ``num``; in random mode a list is
drawn from (uniformly) and a range without ``num`` is a uniform (``scale: log``:
log-uniform) draw. A bad SPEC is a :class:`~hil.schema.ConfigError` naming ``spec.<key>``
before any run.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from hil.schema import ConfigError

#: a metric name -> what it is (per point; over every setpoint step of the run)
METRICS: dict[str, str] = {
    "overshoot_pct": "largest overshoot of any step, % of the step (relative to the final value)",
    "rise_time_s": "longest 10-90 % rise time of any step",
    "settling_2pct_s": "longest 2 % settling time of any step (null: never settles)",
    "settling_5pct_s": "longest 5 % settling time of any step (null: never settles)",
    "steady_state_error": "largest |r - y_final| of any step, rad/s",
    "iae": "integral of |r - y| over the run, rad",
    "ripple_pp_rad_s": "largest peak-to-peak speed over the last 20 % of any step (a limit cycle)",
    "saturation_share": "share of cycles at the command limit",
    # the linearised sampled loop's, from the model (hil/sweep/margins.py), not the run
    "phase_margin_deg": "least phase margin over the gain crossovers (model, backlash in contact)",
    "gain_margin_db": "least gain margin over the -180 deg crossings (model)",
    "ms": "sensitivity peak max |1/(1+L)| (model)",
    "spectral_radius": "largest |eigenvalue| of the closed loop's state matrix (model; < 1: stable)",
}
MARGIN_METRICS = ("phase_margin_deg", "gain_margin_db", "ms", "spectral_radius")
DEFAULT_METRICS = ("overshoot_pct", "settling_5pct_s", "ripple_pp_rad_s", "iae")
MODES = ("grid", "random")
#: points of one sweep (a grid's product too): a SPEC beyond it is refused, not queued
MAX_POINTS = 100_000
SPEC_KEYS = ("base", "mode", "samples", "seed", "duration_s", "speed", "metrics", "parameters")


@dataclass(frozen=True)
class Axis:
    """One swept parameter: a config key path and its values (a list) or a range."""

    path: str
    values: tuple | None = None
    lo: float | None = None
    hi: float | None = None
    num: int | None = None
    log: bool = False

    def grid(self) -> tuple:
        if self.values is not None:
            return self.values
        if self.log:
            return tuple(float(v) for v in np.geomspace(self.lo, self.hi, self.num))
        return tuple(float(v) for v in np.linspace(self.lo, self.hi, self.num))

    def draw(self, rng: np.random.Generator):
        if self.values is not None:
            return self.values[int(rng.integers(len(self.values)))]
        if self.num is not None:
            g = self.grid()
            return g[int(rng.integers(len(g)))]
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))))
        return float(rng.uniform(self.lo, self.hi))


@dataclass(frozen=True)
class SweepSpec:
    base: str
    axes: tuple[Axis, ...]
    mode: str = "grid"
    samples: int | None = None
    seed: int = 0
    duration_s: float | None = None
    true_speed: bool = True
    metrics: tuple[str, ...] = DEFAULT_METRICS
    extra: dict = field(default_factory=dict)

    def points(self) -> list[dict]:
        """Every point as {key path: value}, in a fixed order (grid: row-major over the
        axes as written; random: the seeded draws)."""
        if self.mode == "grid":
            names = [a.path for a in self.axes]
            return [
                dict(zip(names, c, strict=True))
                for c in itertools.product(*(a.grid() for a in self.axes))
            ]
        rng = np.random.default_rng(self.seed)
        return [{a.path: a.draw(rng) for a in self.axes} for _ in range(self.samples or 0)]


def _number(key: str, v, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(key, v, "must be a finite number")
    if positive and v <= 0:
        raise ConfigError(key, v, "must be > 0")
    return float(v)


def _axis(path: str, raw, mode: str) -> Axis:
    key = f"spec.parameters.{path}"
    if not isinstance(path, str) or not path or any(not p for p in path.split(".")):
        raise ConfigError(
            "spec.parameters", path, "a parameter is a config key path such as controller.kp"
        )
    if isinstance(raw, list):
        if not raw:
            raise ConfigError(key, raw, "a list of values needs at least one value")
        return Axis(path, values=tuple(raw))
    if not isinstance(raw, dict):
        raise ConfigError(
            key,
            raw,
            "must be a list of values or a range {from: A, to: B, num: N, scale: linear|log}",
        )
    unknown = set(raw) - {"from", "to", "num", "scale"}
    if unknown or "from" not in raw or "to" not in raw:
        raise ConfigError(
            key, raw, "a range has from and to (numbers), optional num and scale (linear|log)"
        )
    lo, hi = _number(f"{key}.from", raw["from"]), _number(f"{key}.to", raw["to"])
    scale = raw.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise ConfigError(f"{key}.scale", scale, "must be linear or log")
    if scale == "log" and (lo <= 0 or hi <= 0):
        raise ConfigError(key, raw, "a log range needs from and to > 0")
    num = raw.get("num")
    if num is not None and (
        isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_POINTS
    ):
        raise ConfigError(f"{key}.num", num, f"must be an integer 1..{MAX_POINTS}")
    if num is None and mode == "grid":
        raise ConfigError(
            key, raw, "a range in grid mode needs num (how many points); a draw needs mode: random"
        )
    return Axis(path, lo=lo, hi=hi, num=num, log=scale == "log")


def _metrics(raw) -> tuple[str, ...]:
    if raw is None:
        return DEFAULT_METRICS
    if not isinstance(raw, list) or not raw:
        raise ConfigError("spec.metrics", raw, f"must be a non-empty list of {', '.join(METRICS)}")
    for m in raw:
        if m not in METRICS:
            raise ConfigError("spec.metrics", m, f"unknown metric (allowed: {', '.join(METRICS)})")
    return tuple(raw)


def _count(key: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(key, v, f"must be an integer {lo}..{hi}")
    return v


def parse_spec(data) -> SweepSpec:
    """A validated :class:`SweepSpec` from the SPEC's mapping (ConfigError naming spec.<key>)."""
    if not isinstance(data, dict):
        raise ConfigError("spec", data, "must be a mapping with base and parameters")
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise ConfigError(
            f"spec.{unknown[0]}", data[unknown[0]], f"unknown key (allowed: {', '.join(SPEC_KEYS)})"
        )
    base = data.get("base")
    if not isinstance(base, str) or not base:
        raise ConfigError("spec.base", base, "must name the base config (a file or a shipped name)")
    mode = data.get("mode", "grid")
    if mode not in MODES:
        raise ConfigError("spec.mode", mode, "must be grid or random")
    params = data.get("parameters")
    if not isinstance(params, dict) or not params:
        raise ConfigError(
            "spec.parameters", params, "must map at least one config key path to values"
        )
    axes = tuple(_axis(p, v, mode) for p, v in params.items())
    samples = data.get("samples")
    if mode == "random":
        samples = _count("spec.samples", samples, 1, MAX_POINTS)
    elif samples is not None:
        raise ConfigError(
            "spec.samples", samples, "only random mode draws samples (grid: every combination)"
        )
    duration = data.get("duration_s")
    if duration is not None:
        duration = _number("spec.duration_s", duration, positive=True)
    speed = data.get("speed", "true")
    if speed not in ("true", "measured", True):
        raise ConfigError(
            "spec.speed", speed, "must be true (the plant's) or measured (the encoder's)"
        )
    spec = SweepSpec(
        base=base,
        axes=axes,
        mode=mode,
        samples=samples,
        seed=_count("spec.seed", data.get("seed", 0), 0, 2**63 - 1),
        duration_s=duration,
        true_speed=speed != "measured",
        metrics=_metrics(data.get("metrics")),
    )
    n = math.prod(len(a.grid()) for a in axes) if mode == "grid" else samples
    if n > MAX_POINTS:
        raise ConfigError(
            "spec.parameters", f"{n} points", f"a sweep has at most {MAX_POINTS} points"
        )
    return spec
