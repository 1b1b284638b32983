"""`python -m plant_emulator CONFIG [bus args] [--lockstep|--realtime]`, the same as `hil emulate`.

The one upward import (plant_emulator -> hil), in this entry point only: the CLI, config
loading and MCAP logging live in hil; the emulator module itself uses drivers only.
"""

from __future__ import annotations

import sys

from hil.cli import main

if __name__ == "__main__":
    sys.exit(main(["emulate", *sys.argv[1:]]))
