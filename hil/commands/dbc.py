"""`hil dbc --node N [--base ID]`: the rig DBC re-addressed for another node or id base."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivers.protocol import DEFAULT_ID_BASE, Protocol
from hil.commands.common import writing_to
from hil.schema import ConfigError

HELP = "write the rig DBC for another node id or id base"
DESCRIPTION = (
    "Write the rig DBC (drivers/rig.dbc, shipped in the package) re-addressed for node N\n"
    "(1..15) and an id base (default 0x100): SYNC base+0x10, ENCODER base+0x20+N,\n"
    "COMMAND base+0x30+N, DAEMON_HEARTBEAT base+0x40, HEARTBEAT base+0x40+N, EMCY base+0x50+N.\n"
    "Without options: the DBC as shipped (node 1, base 0x100). Decode traffic with\n"
    "  candump vcan0 | python -m cantools decode FILE"
)


def _int(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r} (use 512 or 0x200)") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--node", type=_int, default=1, metavar="N", help="rig node id 1..15 (default 1)"
    )
    parser.add_argument(
        "--base", type=_int, default=DEFAULT_ID_BASE, metavar="ID", help="id base (default 0x100)"
    )
    parser.add_argument("-o", "--output", metavar="FILE", help="write here instead of stdout")


def run(args: argparse.Namespace) -> int:
    try:
        proto = Protocol(node_id=args.node, id_base=args.base)
    except ValueError as exc:
        raise ConfigError("--node/--base", f"{args.node}/{args.base:#x}", str(exc)) from None
    text = proto.dbc_string()
    if args.output:
        with writing_to("-o", args.output):
            Path(args.output).write_text(text, encoding="utf-8")
    else:
        print(text, end="")
    return 0
