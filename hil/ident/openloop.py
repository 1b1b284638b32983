"""The open-loop law: the command is the setpoint, so an excitation table drives the rig.

`hil identify` and `hil commission` run the daemon's own loop with this law in place of
the config's controller and the excitation as the setpoint profile: limits, rate limit,
trips, the stop ramp (which now ramps the command to zero), logging and the rig layer are
the loop's as in any run. Pure: no I/O, no clock.
"""

from __future__ import annotations

import numpy as np


class FeedthroughLaw:
    """u = r: satisfies :class:`hil.control.base.ControlLaw` with no state."""

    integral = 0.0

    def output(self, r: float, y: float) -> float:
        return r

    def commit(self, excess: float, sat_dir: int) -> None:
        return None

    def reset(self) -> None:
        return None

    def initialise(self, u: float, r: float, y: float) -> None:
        return None

    def set_anti_windup(self, method: str, tracking_gain: float | None) -> None:
        return None


class TableProfile:
    """A command table as the loop's setpoint profile (``SetpointProfile``'s interface):
    value i at t = i T from where running began; ``done`` once the table has been played."""

    def __init__(self, table: np.ndarray, period_s: float):
        self.table = np.asarray(table, dtype=float)
        self.period_s = period_s
        self.done = False

    def restart(self) -> None:
        self.done = False

    def replace(self, steps) -> None:
        raise ValueError("an excitation run has no setpoint steps to replace")

    def step(self, t_s: float) -> tuple[float, float]:
        i = round(t_s / self.period_s)
        if i >= self.table.size - 1:
            self.done = True
        v = float(self.table[min(i, self.table.size - 1)])
        return v, v
