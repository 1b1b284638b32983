"""`python -m plant_emulator CONFIG [bus args] [--lockstep|--realtime]`: the same as `hil emulate`.

Stands alone: the options and the run are :mod:`plant_emulator.process`'s (``hil emulate``
uses the same ones); errors map to the same exit statuses as ``hil.cli.main``.
"""

from __future__ import annotations

import sys

from hil.schema import ConfigError
from plant_emulator.process import EXIT_CONFIG, build_parser, run


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(run(args) or 0)
    except ConfigError as exc:
        print(f"hil emulate: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
