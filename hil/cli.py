"""The `hil` command: one subcommand per module in ``hil/commands``.

A subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. A subcommand whose module does not exist yet is listed and answers
"not available yet" with status 3, never a traceback. Config errors exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
import traceback

from hil import __version__
from hil.commands.common import EXIT_CONFIG, EXIT_NOT_AVAILABLE
from hil.schema import ConfigError

#: name -> one-line help used until the module exists
SUBCOMMANDS: dict[str, str] = {
    "run": "run the control daemon against a rig on a CAN bus (rig PC / vcan)",
    "emulate": "play the rig on a CAN bus (plant emulator process)",
    "sim": "daemon loop and emulator in one process, lockstep, on an in-process CAN channel",
    "replay": "re-run a recorded MCAP experiment offline, or put its frames back on a bus",
    "report": "plots and step metrics from an MCAP log",
    "design": "controller design: Dulf FO-PI, Kessler PI, CDM PID (Ma & Hori eq. 14), search",
    "model": "the rig's linear model: transfer function, poles, resonances",
    "config": "validate a config; list or copy the shipped ones; print the reference or JSON Schema",
    "ctl": "talk to a running daemon over its control socket",
    "dbc": "write the rig DBC for another node id or id base",
    "log": "MCAP log tools: info, recover, export (CSV)",
    "identify": "identify the plant: step/chirp/PRBS excitation, first-order and resonance fits",
    "commission": "commissioning checks: sign, counts/rev, encoder noise, the rig's watchdog",
    "sweep": "run a grid or random set of configs through the hil sim path, in parallel",
}


def _load_command(name: str):
    try:
        return importlib.import_module(f"hil.commands.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"hil.commands.{name}":
            return None
        raise


def _exists(name: str) -> bool:
    """Whether a subcommand's module exists, without importing it (imports cost seconds)."""
    return importlib.util.find_spec(f"hil.commands.{name}") is not None


def _selected(argv: list[str]) -> str | None:
    """The subcommand named on the command line: the first word that is one."""
    for word in argv:
        if word in SUBCOMMANDS:
            return word
        if not word.startswith("-"):
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the selected subcommand's module is imported (all if ``argv`` is None)."""
    selected = _selected(argv) if argv is not None else None
    parser = argparse.ArgumentParser(
        prog="hil",
        description=(
            "Hardware-in-the-loop controller daemon over CAN: fractional-order PID^k (Ma & Hori) "
            "and FO-PI (Dulf et al.) at 1 kHz, a plant emulator, MCAP logs and replay."
        ),
        epilog="Config errors exit with status 2; a subcommand not built yet exits with status 3.",
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in SUBCOMMANDS.items():
        load = argv is None or name == selected
        module = _load_command(name) if load else None
        if module is None and (load or not _exists(name)):
            p = sub.add_parser(name, help=f"{help_text} [not available yet]", description=help_text)
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            p.set_defaults(_run=_not_available(name))
        elif module is None:
            sub.add_parser(name, help=help_text)  # listed in --help; imported when selected
        else:
            p = sub.add_parser(
                name,
                help=getattr(module, "HELP", help_text),
                description=getattr(module, "DESCRIPTION", getattr(module, "HELP", help_text)),
                formatter_class=argparse.RawDescriptionHelpFormatter,
            )
            module.add_arguments(p)
            if getattr(p, "_defaults", {}).get("_run") is None:
                p.set_defaults(_run=module.run)
    return parser


def _not_available(name: str):
    def run(_args: argparse.Namespace) -> int:
        print(
            f"hil {name}: not available yet in hil {__version__} (see the project's open issues)",
            file=sys.stderr,
        )
        return EXIT_NOT_AVAILABLE

    return run


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_CONFIG
    try:
        return int(args._run(args) or 0)
    except ConfigError as exc:
        print(f"hil {args.command}: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a clear line for users; the traceback on request
        if os.environ.get("HIL_DEBUG"):
            traceback.print_exc()
        print(
            f"hil {args.command}: error: {type(exc).__name__}: {exc} (HIL_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
