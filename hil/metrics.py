"""Step-response metrics, one definition for every report.

For a step from ``y0`` to the setpoint ``r`` (step size A = r - y0), with y_final the mean
of the last ``final_fraction`` of the record (the steady state actually reached):

- ``overshoot_pct``: max excursion beyond y_final in the step's direction, in % of
  |y_final - y0| (0 if none) — relative to the final value, as MATLAB's ``stepinfo``;
  ``overshoot_setpoint_pct`` is the same relative to the setpoint;
- ``rise_time_s``: 10 % to 90 % of y_final - y0, first crossings, linearly interpolated;
- ``settling_time_s[band]``: time after the step after which |y - y_final| stays within
  band * |y_final - y0|, for the bands 2 % and 5 % (stated in the key: ``"2%"``,
  ``"5%"``); None if never inside at the end;
- ``steady_state_error`` = r - y_final (and ``steady_state_error_pct`` of |A|);
- ``saturation_share``: fraction of samples whose command was limited (if given);
- ``iae`` = int |r - y| dt and ``itae`` = int (t - t0) |r - y| dt from the step time t0
  (trapezoid rule).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

BANDS = (0.02, 0.05)


@dataclass(frozen=True)
class StepMetrics:
    setpoint: float
    initial: float
    final: float
    overshoot_pct: float
    overshoot_setpoint_pct: float
    rise_time_s: float | None
    settling_time_s: dict[str, float | None] = field(default_factory=dict)
    steady_state_error: float = 0.0
    steady_state_error_pct: float = 0.0
    saturation_share: float | None = None
    iae: float = 0.0
    itae: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


def _first_crossing(t: np.ndarray, s: np.ndarray, level: float) -> float | None:
    """First time the (rising) signal s reaches ``level``, linearly interpolated."""
    idx = np.nonzero(s >= level)[0]
    if idx.size == 0:
        return None
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    s0, s1 = s[i - 1], s[i]
    return float(t[i - 1] + (level - s0) / (s1 - s0) * (t[i] - t[i - 1]))


def step_metrics(
    t,
    y,
    setpoint: float,
    *,
    y0: float | None = None,
    t0: float | None = None,
    saturated=None,
    bands: tuple[float, ...] = BANDS,
    final_fraction: float = 0.05,
) -> StepMetrics:
    """Metrics of one step response; ``t0`` is the step time (default t[0])."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.shape != y.shape or t.size < 3:
        raise ValueError("t and y must be 1-D arrays of the same length (>= 3)")
    if t0 is None:
        t0 = float(t[0])
    keep = t >= t0
    t, y = t[keep], y[keep]
    if saturated is not None:
        saturated = np.asarray(saturated, dtype=bool)[keep]
    if y0 is None:
        y0 = float(y[0])
    n_final = max(1, int(round(final_fraction * y.size)))
    y_final = float(np.mean(y[-n_final:]))
    span = y_final - y0
    sign = 1.0 if (setpoint - y0) >= 0 else -1.0
    s = sign * (y - y0)  # rising version
    s_final = sign * span
    if s_final > 0:
        peak = float(np.max(s))
        overshoot = max(0.0, (peak - s_final) / s_final * 100.0)
        t10 = _first_crossing(t, s, 0.1 * s_final)
        t90 = _first_crossing(t, s, 0.9 * s_final)
        rise = None if t10 is None or t90 is None else t90 - t10
    else:
        peak, overshoot, rise = 0.0, 0.0, None
    a = abs(setpoint - y0)
    over_sp = max(0.0, (peak - a) / a * 100.0) if a > 0 and s_final > 0 else 0.0
    settling: dict[str, float | None] = {}
    for band in bands:
        tol = band * abs(span)
        outside = np.nonzero(np.abs(y - y_final) > tol)[0]
        key = f"{band * 100:g}%"
        if outside.size == 0:
            settling[key] = 0.0
        elif outside[-1] == y.size - 1:
            settling[key] = None
        else:
            settling[key] = float(t[outside[-1] + 1] - t0)
    err = np.abs(setpoint - y)
    iae = float(np.trapezoid(err, t)) if hasattr(np, "trapezoid") else float(np.trapz(err, t))
    w = (t - t0) * err
    itae = float(np.trapezoid(w, t)) if hasattr(np, "trapezoid") else float(np.trapz(w, t))
    sse = setpoint - y_final
    return StepMetrics(
        setpoint=float(setpoint),
        initial=float(y0),
        final=y_final,
        overshoot_pct=float(overshoot),
        overshoot_setpoint_pct=float(over_sp),
        rise_time_s=rise,
        settling_time_s=settling,
        steady_state_error=float(sse),
        steady_state_error_pct=float(sse / a * 100.0) if a > 0 else math.nan,
        saturation_share=None if saturated is None else float(np.mean(saturated)),
        iae=iae,
        itae=itae,
    )


def step_summaries(t_s, speed, saturated, steps) -> list[dict]:
    """:func:`step_metrics` per setpoint step of ``steps`` ((t0, value) pairs), as dicts.

    ``t_s``, ``speed`` and ``saturated`` are per-cycle traces (any buffer numpy reads, e.g. a
    run's ``array('d')``); a step with fewer than 3 samples is left out.
    """
    t = np.frombuffer(t_s, dtype=np.float64)
    y = np.frombuffer(speed, dtype=np.float64)
    n = min(t.size, y.size)
    t, y = t[:n], y[:n]
    sat = np.frombuffer(saturated, dtype=np.int8)[:n].astype(bool)
    out = []
    for i, (t0, value) in enumerate(steps):
        t1 = steps[i + 1][0] if i + 1 < len(steps) else math.inf
        keep = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
        if keep.sum() < 3:
            continue
        m = step_metrics(t[keep], y[keep], float(value), t0=float(t0), saturated=sat[keep])
        out.append({"t0_s": float(t0), **m.as_dict()})
    return out
