"""`hil ctl`: talk to a running daemon over its control socket (protocol: docs/ctl.md).

Requests carry values, never paths: `profile FILE` and `reload CONFIG` read the file here
(bounded to 1 MiB, validated as the config loader does) and send its content, so the
daemon never opens a file a client names. Exit 0 when the daemon said ok, 1 when it
refused or is not there, 2 for bad usage or input (nothing is sent then).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import socket
import sys
import time
from pathlib import Path
from typing import Any

from hil.schema import ConfigError

HELP = "talk to a running daemon over its control socket: status, arm, setpoint, stop, ..."
DESCRIPTION = """\
Talk to a running daemon (`hil run` / `hil sim --wall-clock` with a control socket).

  status              state and cause, setpoint, speed, cycle statistics, the log
  watch               status once a second until Ctrl-C
  arm                 arm the daemon (clears a latched rig fault: the operator's act)
  disarm              back to READY from ARMED
  setpoint V          hold the speed setpoint V rad/s (the daemon's limits apply)
  profile FILE        a new setpoint profile: FILE is YAML with a `setpoint:` mapping (a
                      config file) or the mapping itself; read here and sent as content
  set KEY=VALUE ...   change config values at run time, e.g. controller.kp=0.6 (1-64 pairs;
                      VALUE is a YAML scalar: 0.6, true, null, text); limits only tighter
  reload CONFIG       send the text of a whole config file (the reviewed way to loosen a limit)
  stop                ramp the setpoint down to zero under control, then mode 0
  estop               FAULT now: mode 0 within 2 cycles; leaving it needs `reset`
  reset               leave FAULT (nothing re-enables by itself)
  shutdown            end the daemon

The socket: --socket PATH, else --instance NAME, else $HIL_CTL_SOCKET, else
$RUNTIME_DIRECTORY/<instance or hil>.sock, else $XDG_RUNTIME_DIR/hil/<instance or hil>.sock,
else /tmp/hil-<uid>/<instance or hil>.sock.

Exit status: 0 ok; 1 the daemon refused, or no daemon listening; 2 bad usage or input.
"""

#: a reply line read back (a status is a few KB)
MAX_REPLY_BYTES = 4 << 20
MAX_TIMEOUT_S = 3600.0
#: status first shows these keys, in this order
FIRST_KEYS = ("state", "cause")
EXIT_OK, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
#: a number with an exponent and no dot, which YAML 1.1 (PyYAML) reads as a string
_EXPONENT_FLOAT = r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+"


class NoDaemon(Exception):
    """Nobody answers at the socket path: the message names it."""


class CtlClient:
    """One connection to a daemon's control socket; :meth:`request` sends one JSON line and
    reads one back. Usable as a context manager."""

    def __init__(self, path: str | Path, timeout_s: float = 5.0):
        self.path = str(path)
        self.timeout_s = timeout_s
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(self.path)
        except (FileNotFoundError, ConnectionRefusedError, NotADirectoryError) as exc:
            self._sock.close()
            raise NoDaemon(f"no daemon listening at {self.path} ({exc.strerror})") from None
        except PermissionError:
            self._sock.close()
            raise NoDaemon(
                f"no daemon listening at {self.path} for this user: permission denied (the "
                "socket is for the daemon's user and its group)"
            ) from None
        except OSError as exc:
            self._sock.close()
            raise NoDaemon(f"no daemon listening at {self.path} ({exc})") from None
        self._file = self._sock.makefile("rb")

    def request(self, request: dict) -> dict:
        """The daemon's reply to ``request`` (``{"cmd": ..., ...}``)."""
        line = json.dumps(request, allow_nan=False, separators=(",", ":")).encode() + b"\n"
        try:
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                self._sock.sendall(line)  # a refused peer's reply waits to be read all the same
            reply = self._file.readline(MAX_REPLY_BYTES + 1)
        except TimeoutError:
            raise NoDaemon(
                f"no reply from the daemon at {self.path} within {self.timeout_s:g} s"
            ) from None
        except OSError as exc:
            raise NoDaemon(f"the daemon at {self.path} closed the connection ({exc})") from None
        if not reply.endswith(b"\n"):
            raise NoDaemon(f"the daemon at {self.path} closed the connection without a reply")
        try:
            data = json.loads(reply)
        except ValueError:
            data = None
        if not isinstance(data, dict):
            raise NoDaemon(f"the daemon at {self.path} sent a reply that is not a JSON object")
        return data

    def close(self) -> None:
        self._file.close()
        self._sock.close()

    def __enter__(self) -> CtlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the command line ---------------------------------------------------------------------


def _options(parser: argparse.ArgumentParser, suppress: bool) -> None:
    """The connection options, accepted before and after COMMAND (`hil ctl status --json`)."""

    def default(value: Any) -> Any:
        return argparse.SUPPRESS if suppress else value

    parser.add_argument(
        "--socket", metavar="PATH", default=default(None), help="the daemon's socket"
    )
    parser.add_argument(
        "--instance",
        metavar="NAME",
        default=default(None),
        help="the instance's default socket (hil@NAME), instead of --socket",
    )
    parser.add_argument(
        "--json", action="store_true", default=default(False), help="print the reply as JSON"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        metavar="S",
        default=default(5.0),
        help="give up on a reply after S s (default 5)",
    )


_COMMAND_HELP = {
    "status": "state and cause, setpoint, speed, cycle statistics, the log",
    "watch": "status once a second until Ctrl-C",
    "arm": "arm the daemon (clears a latched rig fault)",
    "disarm": "back to READY from ARMED",
    "setpoint": "hold the speed setpoint V rad/s",
    "profile": "a new setpoint profile from a YAML file",
    "set": "change config values at run time: KEY=VALUE ...",
    "reload": "send a whole config file's text",
    "stop": "ramp down to zero under control, then mode 0",
    "estop": "FAULT now: mode 0 within 2 cycles",
    "reset": "leave FAULT",
    "shutdown": "end the daemon",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _options(parser, suppress=False)
    common = argparse.ArgumentParser(add_help=False)
    _options(common, suppress=True)
    sub = parser.add_subparsers(dest="ctl_command", metavar="COMMAND", required=True)
    parsers = {
        name: sub.add_parser(name, help=text, description=text, parents=[common])
        for name, text in _COMMAND_HELP.items()
    }
    parsers["setpoint"].add_argument("value", metavar="V", help="speed setpoint in rad/s")
    parsers["profile"].add_argument("file", metavar="FILE", help="YAML: `setpoint:` or the mapping")
    parsers["set"].add_argument(
        "pairs", metavar="KEY=VALUE", nargs="+", help="e.g. controller.kp=0.6"
    )
    parsers["reload"].add_argument("file", metavar="CONFIG", help="a config file (YAML)")


def socket_path(args: argparse.Namespace) -> Path:
    """--socket, or the default for --instance (one rule with the daemon: default_socket_path)."""
    from hil.daemon.ctl import check_path_length, default_socket_path

    if args.socket is not None and args.instance is not None:
        raise ConfigError("--socket", args.socket, "give --socket or --instance, not both")
    if args.socket is not None and not args.socket:
        raise ConfigError("--socket", args.socket, "must be a path")
    path = Path(args.socket) if args.socket is not None else default_socket_path(args.instance)
    check_path_length(path)
    return path


def checked_timeout(timeout_s: float) -> float:
    if not 0 < timeout_s <= MAX_TIMEOUT_S:  # also NaN
        raise ConfigError("--timeout", timeout_s, f"must be > 0 s and <= {MAX_TIMEOUT_S:g} s")
    return timeout_s


def parse_pairs(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` words to ``{key: scalar}``, VALUE read as a YAML scalar."""
    from hil.config import load_yaml
    from hil.daemon.ctl import MAX_SET_KEY_CHARS, MAX_SET_VALUES, SET_KEY_PATTERN

    if len(pairs) > MAX_SET_VALUES:
        raise ConfigError("KEY=VALUE", len(pairs), f"at most {MAX_SET_VALUES} pairs at once")
    out: dict[str, Any] = {}
    for pair in pairs:
        key, eq, text = pair.partition("=")
        if not eq or len(key) > MAX_SET_KEY_CHARS or not re.fullmatch(SET_KEY_PATTERN, key):
            raise ConfigError(
                "KEY=VALUE", pair, "must be a dotted config key, '=' and a value: controller.kp=0.6"
            )
        if key in out:
            raise ConfigError("KEY=VALUE", pair, f"{key} is given twice")
        if not text.strip():
            raise ConfigError("KEY=VALUE", pair, "needs a value after '=' (null for none)")
        value = load_yaml(text)
        if isinstance(value, str) and re.fullmatch(_EXPONENT_FLOAT, text.strip()):
            value = float(text)  # YAML 1.1 reads 1e9 as text; on a command line it is a number
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(key, text, "must be finite (not .nan or .inf)")
        if value is not None and not isinstance(value, bool | int | float | str):
            raise ConfigError(key, text, "must be a scalar: a number, true/false, null or text")
        out[key] = value
    return out


def read_profile(file: str) -> dict:
    """The validated setpoint section of FILE, as plain data to send."""
    from hil.config import SetpointConfig, _read_bounded, load_yaml
    from hil.schema import from_mapping, to_plain

    try:
        data = load_yaml(_read_bounded(Path(file)))
        if isinstance(data, dict) and "setpoint" in data:
            data = data["setpoint"]
        if not isinstance(data, dict):
            raise ConfigError("setpoint", data, "must be a mapping (steps, ramp_rate_per_s, ...)")
        return to_plain(from_mapping(SetpointConfig, data, "setpoint"))
    except ConfigError as exc:
        raise exc.with_file(file) from None


def read_reload(file: str) -> dict:
    """The config file's text, validated here as the daemon will (so a typo exits 2)."""
    from hil.config import _read_bounded, load_yaml, parse_config
    from hil.daemon.ctl import MAX_SOURCE_CHARS

    try:
        text = _read_bounded(Path(file))
        parse_config(load_yaml(text), file)
    except ConfigError as exc:
        raise (exc if exc.file else exc.with_file(file)) from None
    source = file if file.isprintable() and len(file) <= MAX_SOURCE_CHARS else "<ctl reload>"
    return {"config": text, "source": source}


def build_request(args: argparse.Namespace) -> dict:
    """The request for the command line (files read here); bad input: ConfigError."""
    command = args.ctl_command
    if command == "watch":
        return {"cmd": "status"}
    if command == "setpoint":
        try:
            value = float(args.value)
        except ValueError:
            raise ConfigError("V", args.value, "must be a number (rad/s)") from None
        if not math.isfinite(value):
            raise ConfigError("V", args.value, "must be a finite number (rad/s)")
        return {"cmd": "setpoint", "value": value}
    if command == "profile":
        return {"cmd": "profile", "setpoint": read_profile(args.file)}
    if command == "set":
        return {"cmd": "set", "values": parse_pairs(args.pairs)}
    if command == "reload":
        return {"cmd": "reload", **read_reload(args.file)}
    return {"cmd": command}


# --- output -------------------------------------------------------------------------------


def _scalar_text(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list | dict):
        return json.dumps(value)
    return str(value)


def format_mapping(data: dict, indent: int = 0) -> list[str]:
    """Aligned ``key  value`` lines, ``state`` and ``cause`` first, nested dicts indented."""
    keys = [k for k in FIRST_KEYS if k in data] + [
        k for k in data if k not in FIRST_KEYS and k != "ok"
    ]
    width = max((len(str(k)) for k in keys), default=0)
    pad = " " * indent
    lines: list[str] = []
    for key in keys:
        value = data[key]
        if isinstance(value, dict) and value:
            lines.append(f"{pad}{key}")
            lines.extend(format_mapping(value, indent + 2))
        else:
            lines.append(f"{pad}{str(key).ljust(width)}  {_scalar_text(value)}".rstrip())
    return lines


def show(command: str, reply: dict, as_json: bool) -> int:
    """Print the reply; the exit status."""
    if as_json:
        print(json.dumps(reply, sort_keys=False))
    elif reply.get("ok") is True:
        lines = format_mapping(reply)
        if command not in ("status", "watch"):
            lines = [f"{command}: ok", *lines]
        print("\n".join(lines))
    if reply.get("ok") is not True:
        if not as_json:
            print(
                f"hil ctl {command}: refused: {reply.get('error', 'no reason given')}",
                file=sys.stderr,
            )
        return EXIT_REFUSED
    return EXIT_OK


def watch(client: CtlClient, as_json: bool, period_s: float = 1.0) -> int:
    """`status` once a second until Ctrl-C (then exit 0)."""
    clear = sys.stdout.isatty() and not as_json
    try:
        while True:
            t0 = time.monotonic()
            reply = client.request({"cmd": "status"})
            if clear:
                print("\033[H\033[J", end="")
            elif not as_json:
                print(f"--- {time.strftime('%H:%M:%S')}")
            status = show("watch", reply, as_json)
            sys.stdout.flush()
            if status != EXIT_OK:
                return status
            time.sleep(max(0.0, period_s - (time.monotonic() - t0)))
    except KeyboardInterrupt:
        return EXIT_OK


def run(args: argparse.Namespace) -> int:
    path = socket_path(args)
    timeout_s = checked_timeout(args.timeout)
    request = build_request(args)  # bad input exits 2 before anything is sent
    try:
        with CtlClient(path, timeout_s) as client:
            if args.ctl_command == "watch":
                return watch(client, args.json)
            return show(args.ctl_command, client.request(request), args.json)
    except NoDaemon as exc:
        print(f"hil ctl: {exc}", file=sys.stderr)
        return EXIT_REFUSED
