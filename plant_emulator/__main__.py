"""`python -m plant_emulator CONFIG [bus args] [--lockstep|--realtime]`: the same as `hil emulate`.

The one upward import (plant_emulator -> hil), in this entry point only: the CLI, config
loading and MCAP logging live in hil; the emulator module itself uses drivers only.
It builds just the `emulate` parser instead of calling ``hil.cli.main(["emulate", ...])``,
which imports every subcommand (scipy among them, ~1.6 s here, far more in the test VM);
errors map to the same exit statuses as ``hil.cli.main``.
"""

from __future__ import annotations

import argparse
import sys

from hil.commands import emulate
from hil.commands.common import EXIT_CONFIG
from hil.schema import ConfigError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m plant_emulator",
        description=emulate.DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    emulate.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(emulate.run(args) or 0)
    except ConfigError as exc:
        print(f"hil emulate: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
