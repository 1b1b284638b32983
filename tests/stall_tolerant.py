"""Wall-clock `hil sim` configs that a loaded machine's scheduling stalls cannot FAULT.

A wall-clock run FAULTs when the loop misses ``timing.max_missed_cycles`` deadlines in a row
or when the emulator's own watchdogs (no COMMAND for ``rig.watchdog_s``, no SYNC for
``rig.sync_timeout_s``: they read the wall clock in a wall-clock sim) trip. With the shipped
limits (50 ms) a stall of a shared 2-core CI machine does that (measured: a 135 ms stall). A
test about something else (timestamps, the control socket, the live view) uses these limits,
so that its verdict is the thing it tests, not the machine's load.
"""

from __future__ import annotations

from pathlib import Path

from hil.config import DEFAULT_CONFIG, config_to_dict, load_config

#: missed deadlines in a row before a FAULT (1 s at 1 kHz)
MAX_MISSED_CYCLES = 1000
#: the emulator's COMMAND and SYNC watchdogs, s
RIG_WATCHDOG_S = 5.0


def stall_tolerant(base: Path = DEFAULT_CONFIG) -> dict:
    """``base`` as a dict with the stall-tolerant limits, for a test to edit further."""
    d = config_to_dict(load_config(base))
    d["timing"].update(max_missed_cycles=MAX_MISSED_CYCLES)
    d["rig"].update(watchdog_s=RIG_WATCHDOG_S, sync_timeout_s=RIG_WATCHDOG_S)
    return d


def write_config(d: dict, path: Path) -> Path:
    """``d`` as a YAML config file at ``path``."""
    import yaml

    path.write_text(yaml.safe_dump(d))
    return path
