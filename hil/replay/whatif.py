"""`hil replay --controller CONFIG` (what-if): the pure parts.

The what-if run is CONFIG's experiment (its controller, limits, rig and timing) given the
logged run's setpoint profile (revision 0's ``setpoint:`` section) and length, run in
lockstep by ``hil sim``'s own path (:func:`hil.daemon.inprocess_rig.run_sim`). Both runs'
step metrics come from the one metrics module (:func:`hil.metrics.step_summaries`) on the
traces of their logs, computed as ``hil sim`` computes its summary: time ``plant_time_s``
(n T), the measured ``speed_rad_s``, the ``saturated`` flag, the config's setpoint steps;
and on the emulator's true motor speed where ``/plant/state`` is in the log.
"""

from __future__ import annotations

import dataclasses
import math
from array import array
from collections.abc import Iterable, Mapping, Sequence

from hil.config import ExperimentConfig
from hil.metrics import step_summaries


def whatif_config(
    logged: ExperimentConfig, other: ExperimentConfig, duration_s: float
) -> ExperimentConfig:
    """``other`` with the logged run's setpoint profile and length (a ConfigError when the
    profile is beyond ``other``'s ``limits.speed_max_rad_s``)."""
    return dataclasses.replace(other, setpoint=logged.setpoint, duration_s=duration_s)


def run_length_s(cycles: Sequence[Mapping], period_s: float) -> float:
    """The run's length as ``hil sim`` reports it: (last seq + 1) x T."""
    last = max((r["seq"] for r in cycles if isinstance(r.get("seq"), int)), default=-1)
    return (last + 1) * period_s


@dataclasses.dataclass(frozen=True)
class Traces:
    """Per-cycle traces of a log, as :func:`hil.metrics.step_summaries` reads them."""

    t_s: array
    speed: array
    saturated: array
    true_speed: array | None = None


def traces(cycles: Iterable[Mapping], plant: Mapping[int, Mapping] | None = None) -> Traces:
    """The traces of /hil/cycle records (and the true speed of /plant/state, by seq)."""
    t_s, speed, sat = array("d"), array("d"), array("b")
    true = array("d") if plant else None
    for r in cycles:
        t_s.append(_num(r.get("plant_time_s")))
        speed.append(_num(r.get("speed_rad_s")))
        sat.append(1 if r.get("saturated") else 0)
        if true is not None:
            p = plant.get(r.get("seq"))
            true.append(_num(None if p is None else p.get("motor_speed_rad_s")))
    return Traces(t_s, speed, sat, true)


def _num(v) -> float:
    return math.nan if v is None else float(v)


def metrics(tr: Traces, steps) -> dict[str, list[dict]]:
    """``steps`` (measured speed) and, with the true speed, ``steps_true_speed``: the keys
    and values of ``hil sim --json``."""
    out = {"steps": step_summaries(tr.t_s, tr.speed, tr.saturated, steps)}
    if tr.true_speed is not None:
        out["steps_true_speed"] = step_summaries(tr.t_s, tr.true_speed, tr.saturated, steps)
    return out


#: (label, how to read it from a step's metrics, format)
ROWS = (
    ("overshoot %", lambda m: m["overshoot_pct"], ".2f"),
    ("rise time s", lambda m: m["rise_time_s"], ".4g"),
    ("settling 5 % s", lambda m: m["settling_time_s"].get("5%"), ".4g"),
    ("settling 2 % s", lambda m: m["settling_time_s"].get("2%"), ".4g"),
    ("steady-state error rad/s", lambda m: m["steady_state_error"], "+.4g"),
    ("IAE rad", lambda m: m["iae"], ".4g"),
    ("saturation share", lambda m: m["saturation_share"], ".3f"),
)


def _cell(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def side_by_side(
    logged: Sequence[dict], whatif: Sequence[dict], names: tuple[str, str], label: str
) -> list[str]:
    """A text table: per setpoint step, each metric of both runs and the difference."""
    a_name, b_name = names
    w = max(12, len(a_name), len(b_name))
    lines = []
    by_t = {m["t0_s"]: m for m in whatif}
    for a in logged:
        b = by_t.get(a["t0_s"])
        lines.append(f"step @ {a['t0_s']:g} s -> {a['setpoint']:g} rad/s ({label} speed)")
        lines.append(f"  {'':26}{a_name:>{w}}  {b_name:>{w}}")
        for name, get, spec in ROWS:
            va = get(a)
            vb = None if b is None else get(b)
            lines.append(f"  {name:26}{_cell(va, spec):>{w}}  {_cell(vb, spec):>{w}}")
    return lines
