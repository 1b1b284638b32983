"""`hil emulate CONFIG [bus args] [--lockstep|--realtime]`: the plant emulator process.

The options and the run are the rig package's (:mod:`plant_emulator.process`, which
``python -m plant_emulator`` runs too); this module only makes them a hil subcommand.
"""

from __future__ import annotations

from plant_emulator.process import DESCRIPTION, add_arguments, run

HELP = "play the rig on a CAN bus (plant emulator process)"

__all__ = ["DESCRIPTION", "HELP", "add_arguments", "run"]
