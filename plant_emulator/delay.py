"""The lockstep command-delay rule, written once: the config, the emulator settings and
``EmulatorSettings.from_config`` all call :func:`check_command_delay`.

A lockstep plant applies the command answering SYNC(n) from t_n + d. In immediate mode d
is ``timing.computation_delay_s`` and must be given and > 0: it is never silently zero
(the command would act before the daemon could have computed it) nor silently T (that is
synchronous mode). In synchronous mode null means T and any d >= 0 is allowed. A realtime
plant has no d (commands act when they arrive), so there is nothing to check.

Light to import (``hil.config`` imports it): only :mod:`hil.schema`.
"""

from __future__ import annotations

from hil.schema import ConfigError

#: the config key the delay comes from (named in the error)
DELAY_KEY = "timing.computation_delay_s"


def check_command_delay(cycle_mode: str, plant_clock: str, delay_s: float | None) -> None:
    """Raise :class:`~hil.schema.ConfigError` (a ValueError) unless ``delay_s`` may be d.

    ``delay_s`` is the configured ``timing.computation_delay_s`` (None: not set) or an
    already resolved delay; the error names the key, the value and what is allowed.
    """
    if plant_clock != "lockstep":
        return
    if cycle_mode == "immediate":
        if delay_s is None or not delay_s > 0.0:
            raise ConfigError(
                DELAY_KEY,
                delay_s,
                "must be > 0 s in immediate mode with a lockstep plant "
                "(the command delay d is never silently zero or T)",
            )
    elif delay_s is not None and not delay_s >= 0.0:
        raise ConfigError(
            DELAY_KEY, delay_s, "must be >= 0 s with a lockstep plant (null: T in synchronous mode)"
        )
