"""The speed reference of an experiment: ``setpoint.steps``, slew-limited, with the offset."""

from __future__ import annotations


class SetpointProfile:
    """Piecewise-constant steps, optionally slew-limited; ``offset_pct`` added on top."""

    def __init__(self, sp, period_s: float):
        self.steps = [(float(t), float(v)) for t, v in sp.steps]
        self.factor = 1.0 + sp.offset_pct / 100.0
        self.max_step = None if sp.ramp_rate_per_s is None else sp.ramp_rate_per_s * period_s
        self._i = 0
        self._value: float | None = None

    def restart(self) -> None:
        """Back to t = 0 (a new run: the profile plays from where running begins)."""
        self._i = 0
        self._value = None

    def replace(self, steps) -> None:
        """New steps (``[(t_s, value), ...]``, t from the caller's new origin), continuing
        from the current value (a slew limit ramps from it, not from zero)."""
        self.steps = [(float(t), float(v)) for t, v in steps]
        self._i = 0

    def target(self, t_s: float) -> float:
        steps = self.steps
        while self._i + 1 < len(steps) and steps[self._i + 1][0] <= t_s + 1e-12:
            self._i += 1
        return steps[self._i][1]

    def step(self, t_s: float) -> tuple[float, float]:
        """(reference, setpoint given to the controller) at ``t_s``; call once per cycle."""
        target = self.target(t_s)
        v = self._value
        if self.max_step is None or v is None:
            v = target if self.max_step is None else 0.0
        if self.max_step is not None:
            v = min(max(target, v - self.max_step), v + self.max_step)
        self._value = v
        return v, v * self.factor
