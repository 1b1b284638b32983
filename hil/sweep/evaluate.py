"""One sweep point: the base config with its overrides, validated as `hil config check` does,
run through the `hil sim` path (lockstep, no log) and reduced to metrics.

A point whose config is refused (a key that does not exist, a value out of range, a rig it
cannot run on) is an error row naming the key, never an exception: one bad point does not
end a sweep of a thousand.
"""

from __future__ import annotations

import copy
import math
import time

import numpy as np

from hil.schema import ConfigError


def with_overrides(base: dict, overrides: dict) -> dict:
    """A deep copy of the config mapping ``base`` with each ``a.b.c: value`` set (a missing
    intermediate mapping is created, so the config's own check names a wrong key)."""
    out = copy.deepcopy(base)
    for path, value in overrides.items():
        node = out
        parts = path.split(".")
        for p in parts[:-1]:
            nxt = node.get(p) if isinstance(node, dict) else None
            if not isinstance(nxt, dict):
                if not isinstance(node, dict):
                    raise ConfigError(path, value, f"{p!r} is not a mapping in the base config")
                nxt = node[p] = {}
            node = nxt
        node[parts[-1]] = value
    return out


def check_paths(base: dict, paths) -> None:
    """Every swept key path must be a key of the resolved base config (a SPEC error, exit 2,
    before any run: it would fail every point alike)."""
    for path in paths:
        node = base
        for depth, p in enumerate(path.split(".")):
            if not isinstance(node, dict) or p not in node:
                here = ".".join(path.split(".")[:depth]) or "<top level>"
                keys = ", ".join(node) if isinstance(node, dict) else "none: not a mapping"
                raise ConfigError(
                    f"spec.parameters.{path}",
                    p,
                    f"not a key of the base config at {here} (keys: {keys})",
                )
            node = node[p]


def point_config(base: dict, overrides: dict, duration_s: float | None, index: int = 0):
    """The point's validated config (ConfigError as `hil config check` and `hil sim` give)."""
    from drivers.protocol import Protocol
    from hil.config import parse_config
    from hil.daemon.busload import checked_bus_load
    from hil.daemon.inprocess_rig import check_sim_config

    data = with_overrides(base, overrides)
    if duration_s is not None:
        data["duration_s"] = duration_s
    cfg = parse_config(data, f"sweep point {index}")
    check_sim_config(cfg)
    checked_bus_load(cfg, Protocol.shared(cfg.bus.node_id, cfg.bus.id_base))
    return cfg


def _worst(steps: list[dict], get) -> float | None:
    vals = [get(s) for s in steps]
    if any(v is None for v in vals):
        return None
    return max(vals) if vals else None


def _ripple(t: np.ndarray, y: np.ndarray, steps) -> float:
    """Largest peak-to-peak speed over the last 20 % of each step's interval."""
    worst = 0.0
    for i, (t0, _) in enumerate(steps):
        t1 = min(steps[i + 1][0] if i + 1 < len(steps) else math.inf, t[-1] + 1e-12)
        keep = (t >= t0 + 0.8 * (t1 - t0)) & (t < t1)
        if keep.sum() >= 2:
            worst = max(worst, float(np.ptp(y[keep])))
    return worst


def margin_metrics(cfg, metrics) -> dict:
    """The model's margins asked for in ``metrics`` (None each, with ``margins_error``, when
    the model has none: a delay beyond T, a controller whose response never settles)."""
    from hil.sweep.spec import MARGIN_METRICS

    want = [m for m in metrics if m in MARGIN_METRICS]
    if not want:
        return {}
    from hil.sweep.margins import margins  # scipy.linalg: 0.5 s to import, only for these

    try:
        m = margins(cfg).as_dict()
    except (ValueError, np.linalg.LinAlgError) as exc:
        return {**dict.fromkeys(want), "margins_error": str(exc)}
    return {k: m[k] for k in want}


def metrics_of(cfg, result, true_speed, metrics, *, use_true: bool) -> dict:
    """The named metrics of one run (:data:`hil.sweep.spec.METRICS`), from
    :func:`hil.metrics.step_summaries`: one definition of every step metric."""
    from hil.metrics import step_summaries

    speed = true_speed if use_true else result.speed
    steps_cfg = cfg.setpoint.steps
    steps = step_summaries(result.t_s, speed, result.saturated, steps_cfg)
    t = np.frombuffer(result.t_s, dtype=np.float64)
    y = np.frombuffer(speed, dtype=np.float64)[: t.size]
    t = t[: y.size]
    sat = np.frombuffer(result.saturated, dtype=np.int8)[: t.size]
    table = {
        "overshoot_pct": lambda: _worst(steps, lambda s: s["overshoot_pct"]),
        "rise_time_s": lambda: _worst(steps, lambda s: s["rise_time_s"]),
        "settling_2pct_s": lambda: _worst(steps, lambda s: s["settling_time_s"]["2%"]),
        "settling_5pct_s": lambda: _worst(steps, lambda s: s["settling_time_s"]["5%"]),
        "steady_state_error": lambda: _worst(steps, lambda s: abs(s["steady_state_error"])),
        "iae": lambda: sum(s["iae"] for s in steps),
        "ripple_pp_rad_s": lambda: _ripple(t, y, steps_cfg),
        "saturation_share": lambda: float(np.mean(sat != 0)) if sat.size else 0.0,
    }
    return {m: table[m]() for m in metrics if m in table}


def evaluate_point(
    base: dict,
    index: int,
    overrides: dict,
    *,
    duration_s: float | None,
    metrics: tuple[str, ...],
    use_true: bool = True,
    seed: int = 0,
) -> dict:
    """One row: {index, params, state, error, wall_s, <metrics>}; an error row for a bad point."""
    from hil.daemon.inprocess_rig import run_sim

    row: dict = {"index": index, "params": dict(overrides), "state": None, "error": None}
    wall0 = time.perf_counter()
    try:
        cfg = point_config(base, overrides, duration_s, index)
    except ConfigError as exc:
        row.update(state="config_error", error=str(exc), **dict.fromkeys(metrics))
        return row
    try:
        sim = run_sim(cfg, seed=seed)
        row.update(metrics_of(cfg, sim.result, sim.true_speed, metrics, use_true=use_true))
        row.update(margin_metrics(cfg, metrics))
        row["state"] = sim.result.state
        if sim.result.state not in ("finished", "stopped"):
            row["error"] = sim.result.reason or sim.result.state
    except Exception as exc:  # a run that breaks is this point's result, not the sweep's end
        row.update(state="error", error=f"{type(exc).__name__}: {exc}", **dict.fromkeys(metrics))
    row["wall_s"] = time.perf_counter() - wall0
    return row


def finite_or_none(x):
    return x if not isinstance(x, float) or math.isfinite(x) else None
