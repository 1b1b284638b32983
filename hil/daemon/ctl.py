"""The daemon's control socket: the server `hil ctl` talks to (protocol: docs/ctl.md).

A Unix stream socket carrying JSON lines: one request object per line, one reply object per
line, as many requests per connection as the client likes. The server knows nothing of the
loop: it checks who the peer is (SO_PEERCRED), bounds and validates each request the way
the config loader does (:mod:`hil.schema`'s wording), and hands a :class:`CtlRequest` to the
handler, whose dict is the reply. It runs on its own threads (one accept thread, one thread
per connection, at most :data:`MAX_CONNECTIONS`), so a slow or idle client never holds up
another, nor the loop, nor :meth:`CtlServer.close`.

The handler is called from the connection threads, up to :data:`MAX_CONNECTIONS` at once:
it must be thread-safe (hand the request to the loop through a queue, or take a lock).
"""

from __future__ import annotations

import contextlib
import difflib
import grp
import json
import math
import os
import pwd
import re
import select
import socket
import stat
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.daemon.rig_lock import runtime_dir
from hil.schema import ConfigError, convert, short_repr

#: the longest request line (a reloaded config is at most 1 MiB, JSON-escaped it can double)
MAX_REQUEST_BYTES = 2 << 20
#: connections served at once; one more gets an error reply and is closed
MAX_CONNECTIONS = 8
#: entries of one `set` request
MAX_SET_VALUES = 64
#: the longest `reload` source name shown in messages and logs
MAX_SOURCE_CHARS = 255
#: bytes of a socket path: sun_path is 108 bytes with its terminating NUL
MAX_SOCKET_PATH_BYTES = 107
#: a connection with no complete request for this long is closed (`watch` sends one a second)
IDLE_TIMEOUT_S = 300.0
#: a reply the client does not read within this closes the connection
SEND_TIMEOUT_S = 5.0
#: what `close()` waits for a thread busy in the handler before leaving it (daemon threads)
JOIN_TIMEOUT_S = 1.0

COMMANDS = (
    "status",
    "arm",
    "disarm",
    "setpoint",
    "profile",
    "set",
    "reload",
    "stop",
    "estop",
    "reset",
    "shutdown",
)
#: `set` keys: a dotted config key path, e.g. `controller.kp`, `limits.anti_windup.gain`
SET_KEY_PATTERN = r"[a-z_][a-z0-9_]*(\.[a-z_][a-z0-9_]*)+"
MAX_SET_KEY_CHARS = 128


@dataclass(frozen=True)
class CtlRequest:
    """One validated request and its peer (from SO_PEERCRED at connect)."""

    command: str  # one of COMMANDS
    args: dict  # validated per command: see parse_request
    uid: int
    gid: int
    pid: int


#: the request in, the reply out: ``{"ok": bool, "error"?: str, ...}`` (JSON-able)
Handler = Callable[[CtlRequest], dict]
#: ``(level, message)``: "info" for an accepted request, "warning" for a refused one
EventSink = Callable[[str, str], object]


class CtlSocketError(ConfigError):
    """The socket cannot be set up: names the path (or group) and why. A ConfigError, so
    the command line exits with status 2 and touches no bus."""


class _RequestTooLong(Exception):
    pass


class _Idle(Exception):
    pass


# --- the request: bytes -> (command, validated args) -------------------------------------


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ConfigError(key, value, "duplicate key (JSON would keep the last; send one)")
        out[key] = value
    return out


def _decode(line: bytes) -> Any:
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            "<request>", "<bytes>", f"is not UTF-8 (byte 0x{line[exc.start]:02x} at {exc.start})"
        ) from None
    try:
        # NaN, Infinity and 1e999 load as floats: every argument's check refuses them by key
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            "<request>", text, f"is not JSON ({exc.msg} at column {exc.colno})"
        ) from None
    except ConfigError:
        raise
    except RecursionError:
        raise ConfigError("<request>", "<json>", "is nested too deeply") from None
    except ValueError as exc:  # e.g. an integer beyond sys.get_int_max_str_digits()
        raise ConfigError("<request>", "<json>", f"cannot be read: {exc}"[:200]) from None


def _short(key: str, limit: int = 40) -> str:
    return key if len(key) <= limit else key[: limit - 3] + "..."


def _did_you_mean(word: Any, options: tuple[str, ...]) -> str:
    if not isinstance(word, str) or len(word) > 40:  # difflib's cost grows with the length
        return ""
    close = difflib.get_close_matches(word, options, n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def _check_keys(args: dict, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    allowed = required + optional
    for key in args:
        if key not in allowed:
            what = ", ".join(("cmd", *allowed))
            hint = _did_you_mean(key, allowed)
            raise ConfigError(_short(key), args[key], f"unknown key{hint} (allowed: {what})")
    for key in required:
        if key not in args:
            raise ConfigError(key, None, "is required")


def _no_args(args: dict) -> dict:
    _check_keys(args, ())
    return {}


def _setpoint_args(args: dict) -> dict:
    from hil.config import MAX_SPEED_RAD_S

    _check_keys(args, ("value",))
    bounds = {"ge": -MAX_SPEED_RAD_S, "le": MAX_SPEED_RAD_S, "unit": "rad/s"}
    return {"value": convert(float, args["value"], "value", bounds)}


def _profile_args(args: dict) -> dict:
    from hil.config import SetpointConfig
    from hil.schema import from_mapping, to_plain

    _check_keys(args, ("setpoint",))
    mapping = args["setpoint"]
    if not isinstance(mapping, dict):
        raise ConfigError("setpoint", mapping, "must be a mapping, as the config's setpoint:")
    return {"setpoint": to_plain(from_mapping(SetpointConfig, mapping, "setpoint"))}


def _scalar(key: str, value: Any) -> Any:
    if value is None or isinstance(value, bool | int):
        return value
    if isinstance(value, float):
        return convert(float, value, key)  # refuses NaN and infinities
    if isinstance(value, str):
        return convert(str, value, key)
    raise ConfigError(key, value, "must be a scalar (number, string, true/false or null)")


def _set_args(args: dict) -> dict:
    _check_keys(args, ("values",))
    values = args["values"]
    if not isinstance(values, dict) or not 1 <= len(values) <= MAX_SET_VALUES:
        raise ConfigError(
            "values", values, f"must be a mapping of 1 to {MAX_SET_VALUES} dotted keys to scalars"
        )
    out = {}
    for key, value in values.items():
        if len(key) > MAX_SET_KEY_CHARS or not re.fullmatch(SET_KEY_PATTERN, key):
            raise ConfigError(
                "values", key, "keys must be dotted config keys like controller.kp (a-z 0-9 _)"
            )
        out[key] = _scalar(f"values.{key}", value)
    return {"values": out}


def _reload_args(args: dict) -> dict:
    """The text's shape only: the handler loads it as a config (one parse, naming source)."""
    from hil.config import MAX_FILE_BYTES

    _check_keys(args, ("config",), ("source",))
    source = convert(str, args.get("source", "<ctl reload>"), "source")
    if not 0 < len(source) <= MAX_SOURCE_CHARS or not source.isprintable():
        raise ConfigError("source", source, f"must be 1-{MAX_SOURCE_CHARS} printable characters")
    text = args["config"]
    if not isinstance(text, str):
        raise ConfigError("config", text, "must be the config file's text (a string)")
    if len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise ConfigError("config", "<text>", f"is larger than {MAX_FILE_BYTES >> 20} MiB")
    return {"config": text, "source": source}


_VALIDATORS: dict[str, Callable[[dict], dict]] = {
    **{name: _no_args for name in COMMANDS},
    "setpoint": _setpoint_args,
    "profile": _profile_args,
    "set": _set_args,
    "reload": _reload_args,
}


def parse_request(line: bytes) -> tuple[str, dict]:
    """``(command, args)`` of one request line, or a ConfigError naming the key, the value
    and what is allowed. The args handed on: ``setpoint``: ``{"value": float}`` (rad/s);
    ``profile``: ``{"setpoint": mapping}``, valid as the config's setpoint section (plain
    data, normalised); ``set``: ``{"values": {key: scalar}}``; ``reload``: ``{"config": YAML
    text of at most 1 MiB, "source": name}``, the text for the handler to load; others ``{}``."""
    data = _decode(line)
    if not isinstance(data, dict):
        raise ConfigError("<request>", data, 'must be a JSON object {"cmd": ..., ...}')
    args = dict(data)
    cmd = args.pop("cmd", None)
    if cmd is None:
        raise ConfigError("cmd", None, f"is required: one of {', '.join(COMMANDS)}")
    if cmd not in COMMANDS:
        hint = _did_you_mean(cmd, COMMANDS)
        raise ConfigError("cmd", cmd, f"unknown command{hint} (allowed: {', '.join(COMMANDS)})")
    try:
        return cmd, _VALIDATORS[cmd](args)
    except ConfigError as exc:
        exc.command = cmd  # for the event: which command was refused
        raise
    except RecursionError:
        raise ConfigError(cmd, "<json>", "is nested too deeply") from None


def error_reply(exc: ConfigError) -> dict:
    return {"ok": False, "error": str(exc), "key": exc.key_path}


def _json_safe(value: Any) -> Any:
    """A reply as strict JSON data: non-finite floats become null (a fault's NaN speed)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def encode_reply(reply: Any) -> bytes:
    """One reply line; a handler reply that is not a dict with a bool ``ok``, or not JSON-able,
    becomes an internal error (the handler's bug, told to the client)."""
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        reply = {"ok": False, "error": f"internal: bad reply from the handler: {short_repr(reply)}"}
    try:
        text = json.dumps(_json_safe(reply), allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError) as exc:
        text = json.dumps({"ok": False, "error": f"internal: reply not JSON: {exc}"[:300]})
    return text.encode() + b"\n"


# --- the peer -----------------------------------------------------------------------------


def peer_credentials(conn: socket.socket) -> tuple[int, int, int]:
    """``(pid, uid, gid)`` of the connected peer, from the kernel (SO_PEERCRED)."""
    size = struct.calcsize("3i")
    return struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, size))


def in_group(uid: int, gid: int, group_gid: int) -> bool:
    """The peer's primary gid, its passwd entry's group, or a supplementary membership."""
    if gid == group_gid:
        return True
    try:
        user = pwd.getpwuid(uid)
        members = grp.getgrgid(group_gid).gr_mem
    except KeyError:
        return False
    return user.pw_gid == group_gid or user.pw_name in members


def refusal(uid: int, gid: int, owner_uid: int, group: tuple[str, int] | None) -> str | None:
    """Why a peer is refused, or None: it must be the daemon's user or in its group."""
    if uid == owner_uid or (group is not None and in_group(uid, gid, group[1])):
        return None
    also = f" nor in group {group[0]!r}" if group is not None else ""
    return f"permission denied: uid {uid} is not the daemon's user (uid {owner_uid}){also}"


def resolve_group(group: str | None) -> tuple[str, int] | None:
    """``(name, gid)`` of a group given by name or number; a missing one is an error."""
    if group is None:
        return None
    try:
        entry = grp.getgrgid(int(group)) if group.isdigit() else grp.getgrnam(group)
    except (KeyError, OverflowError):
        raise CtlSocketError("ctl group", group, "no such group on this system") from None
    return entry.gr_name, entry.gr_gid


# --- the socket file ----------------------------------------------------------------------


#: the service's RuntimeDirectory (deploy/hil@.service: RuntimeDirectory=hil)
SERVICE_RUNTIME_DIR = Path("/run/hil")


def default_socket_path(instance: str | None = None) -> Path:
    """``$HIL_CTL_SOCKET``, else ``$RUNTIME_DIRECTORY/<name>.sock`` (systemd's
    RuntimeDirectory, the first if several), else for an instance the service's
    ``/run/hil/<name>.sock`` when it exists (an operator's shell has no RUNTIME_DIRECTORY),
    else ``$XDG_RUNTIME_DIR/hil/<name>.sock``, else ``/tmp/hil-<uid>/<name>.sock``;
    ``<name>`` is the instance, or ``hil``."""
    from hil.config import NAME_PATTERN

    if instance is not None and not re.fullmatch(NAME_PATTERN, instance):
        raise ConfigError(
            "--instance",
            instance,
            "must be 1-64 of A-Z a-z 0-9 . _ -, starting with one of A-Z a-z 0-9",
        )
    explicit = os.environ.get("HIL_CTL_SOCKET")
    if explicit:
        return Path(explicit)
    name = f"{instance or 'hil'}.sock"
    if os.path.isabs(os.environ.get("RUNTIME_DIRECTORY", "").split(":")[0]):
        return runtime_dir() / name
    service = SERVICE_RUNTIME_DIR / name  # the systemd unit's, seen from an operator's shell
    if instance is not None and service.exists():
        return service
    return runtime_dir() / name


def check_path_length(path: Path) -> None:
    size = len(os.fsencode(str(path)))
    if size > MAX_SOCKET_PATH_BYTES:
        raise CtlSocketError(
            "ctl socket",
            str(path),
            f"is {size} bytes; a Unix socket path is at most {MAX_SOCKET_PATH_BYTES} bytes",
        )


def prepare_parent(parent: Path, group: tuple[str, int] | None) -> None:
    """Create the socket's folder (0700, or 0750 for the group) if missing; refuse one that
    another user could use to replace the socket (someone else's, or writable unsticky)."""
    if not parent.exists():
        try:
            parent.mkdir(parents=True, mode=0o700)
            if group is not None:
                os.chown(parent, -1, group[1])
            os.chmod(parent, 0o750 if group is not None else 0o700)
        except OSError as exc:
            raise CtlSocketError(
                "ctl socket folder", str(parent), f"cannot create: {exc}"
            ) from None
    st = os.stat(parent)
    if not stat.S_ISDIR(st.st_mode):
        raise CtlSocketError("ctl socket folder", str(parent), "is not a folder")
    if st.st_uid not in (os.geteuid(), 0):
        raise CtlSocketError(
            "ctl socket folder",
            str(parent),
            f"belongs to uid {st.st_uid}, not to this user or root",
        )
    if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
        raise CtlSocketError(
            "ctl socket folder",
            str(parent),
            f"is writable by others (mode {stat.S_IMODE(st.st_mode):04o}) without the sticky bit",
        )


def clear_stale(path: Path) -> None:
    """Remove a socket file nobody listens on; a live one means another daemon."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise CtlSocketError("ctl socket", str(path), "exists and is not a socket; not removed")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(1.0)
    try:
        probe.connect(str(path))
    except (ConnectionRefusedError, FileNotFoundError):
        path.unlink(missing_ok=True)  # stale: its daemon is gone
        return
    except TimeoutError:
        pass  # a listener with a full backlog: alive
    except OSError as exc:
        raise CtlSocketError("ctl socket", str(path), f"cannot probe it: {exc}") from None
    finally:
        probe.close()
    raise CtlSocketError(
        "ctl socket", str(path), "another daemon is running (it accepts connections there)"
    )


def bind_socket(path: Path, group: tuple[str, int] | None) -> socket.socket:
    """The listening socket at ``path``, mode 0600 (0660 and chgrp for the group).

    Between bind and chmod the file has the umask's mode; peers are checked by SO_PEERCRED
    whatever the mode, so that moment admits nobody."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(str(path))
    except OSError as exc:
        sock.close()
        raise CtlSocketError("ctl socket", str(path), f"cannot bind: {exc}") from None
    try:
        if group is not None:
            os.chown(path, -1, group[1])
        os.chmod(path, 0o660 if group is not None else 0o600)
        sock.listen(16)
    except OSError as exc:
        sock.close()
        path.unlink(missing_ok=True)
        what = f"group {group[0]!r}: " if group is not None else ""
        raise CtlSocketError("ctl socket", str(path), f"cannot set {what}{exc}") from None
    return sock


# --- the server ---------------------------------------------------------------------------


class CtlServer:
    """The control socket served on daemon threads; see the module docstring."""

    def __init__(
        self,
        path: str | Path,
        handler: Handler,
        *,
        group: str | None = None,
        on_event: EventSink | None = None,
        max_connections: int = MAX_CONNECTIONS,
        idle_timeout_s: float = IDLE_TIMEOUT_S,
    ):
        self.path = Path(os.path.abspath(path))
        self.handler = handler
        self.group = group
        self.on_event = on_event
        self.max_connections = max_connections
        self.idle_timeout_s = idle_timeout_s
        self.owner_uid = os.geteuid()
        self._group: tuple[str, int] | None = None
        self._listener: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._identity: tuple[int, int] | None = None
        self._accept_thread: threading.Thread | None = None
        self._conns: dict[socket.socket, threading.Thread] = {}
        self._lock = threading.Lock()
        self._closed = False

    def start(self) -> None:
        """Check, bind and listen, then serve on a daemon thread. Errors: CtlSocketError."""
        if self._listener is not None or self._closed:
            raise RuntimeError("a CtlServer starts once")
        check_path_length(self.path)
        self._group = resolve_group(self.group)
        prepare_parent(self.path.parent, self._group)
        clear_stale(self.path)
        self._listener = bind_socket(self.path, self._group)
        st = os.stat(self.path)
        self._identity = (st.st_dev, st.st_ino)
        self._wake_r, self._wake_w = socket.socketpair()
        self._accept_thread = threading.Thread(
            target=self._accept_loop, name="hil-ctl-accept", daemon=True
        )
        self._accept_thread.start()

    def close(self) -> None:
        """Stop serving, wake every connection, unlink the socket if it is still ours.
        Idempotent; a handler still running after JOIN_TIMEOUT_S is left to finish."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            conns = dict(self._conns)
        if self._wake_w is not None:
            self._wake_w.send(b"x")  # never read: wakes every select from now on
        for conn in conns:
            _shutdown(conn)
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        for thread in [self._accept_thread, *conns.values()]:
            if thread is not None:
                thread.join(max(0.0, deadline - time.monotonic()))
        if self._listener is not None:
            self._listener.close()
            self._unlink_if_ours()

    def __enter__(self) -> CtlServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def serving(self) -> bool:
        """Whether the accept thread runs (from start() until close())."""
        return self._accept_thread is not None and self._accept_thread.is_alive()

    @property
    def connections(self) -> int:
        with self._lock:
            return len(self._conns)

    def _unlink_if_ours(self) -> None:
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return
        if (st.st_dev, st.st_ino) == self._identity:  # not a later daemon's socket
            self.path.unlink(missing_ok=True)

    def _report(self, level: str, message: str) -> None:
        if self.on_event is None:
            return
        with contextlib.suppress(Exception):  # an event sink's fault must not end the server
            self.on_event(level, message)

    def _accept_loop(self) -> None:
        assert self._listener is not None and self._wake_r is not None
        while True:
            ready, _, _ = select.select([self._listener, self._wake_r], [], [])
            if self._wake_r in ready:
                return
            try:
                conn, _ = self._listener.accept()
            except OSError:  # EMFILE and the like: wait a little instead of spinning
                select.select([self._wake_r], [], [], 0.1)
                continue
            try:
                self._admit(conn)
            except Exception:  # e.g. SO_PEERCRED failing on a peer already gone
                conn.close()

    def _admit(self, conn: socket.socket) -> None:
        conn.settimeout(SEND_TIMEOUT_S)
        pid, uid, gid = peer_credentials(conn)
        why = refusal(uid, gid, self.owner_uid, self._group)
        if why is None:
            with self._lock:
                if self._closed:
                    why = "the daemon is closing its control socket"
                elif len(self._conns) >= self.max_connections:
                    why = f"busy: {self.max_connections} ctl connections already open; try again"
                else:
                    thread = threading.Thread(
                        target=self._serve,
                        args=(conn, (pid, uid, gid)),
                        daemon=True,
                        name=f"hil-ctl-{pid}",
                    )
                    self._conns[conn] = thread
                    thread.start()
                    return
        self._report("warning", f"ctl connection from uid {uid} pid {pid}: refused: {why}")
        _send_quietly(conn, encode_reply({"ok": False, "error": why}))
        conn.close()

    def _serve(self, conn: socket.socket, peer: tuple[int, int, int]) -> None:
        pid, uid, _gid = peer
        try:
            for line in self._lines(conn):
                conn.sendall(encode_reply(self._respond(line, peer)))
        except _RequestTooLong:
            why = f"request longer than {MAX_REQUEST_BYTES >> 20} MiB; connection closed"
            self._report("warning", f"ctl request from uid {uid} pid {pid}: refused: {why}")
            _send_quietly(conn, encode_reply({"ok": False, "error": why}))
        except _Idle:
            why = f"no request for {self.idle_timeout_s:g} s; connection closed"
            _send_quietly(conn, encode_reply({"ok": False, "error": why}))
        except OSError:  # the client left, or did not read its replies (SEND_TIMEOUT_S)
            pass
        finally:
            with self._lock:
                self._conns.pop(conn, None)
            conn.close()

    def _lines(self, conn: socket.socket) -> Iterator[bytes]:
        """Request lines as they complete (blank ones skipped; a last one without its
        newline counts at end of file); ends when the server closes."""
        assert self._wake_r is not None
        buf = bytearray()
        scanned = 0
        deadline = time.monotonic() + self.idle_timeout_s
        while True:
            end = buf.find(b"\n", scanned)
            if end >= 0:
                line, scanned = bytes(buf[:end]), 0
                del buf[: end + 1]
                if len(line) > MAX_REQUEST_BYTES:
                    raise _RequestTooLong
                deadline = time.monotonic() + self.idle_timeout_s
                if line.strip():
                    yield line
                continue
            scanned = len(buf)
            if len(buf) > MAX_REQUEST_BYTES:
                raise _RequestTooLong
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise _Idle
            ready, _, _ = select.select([conn, self._wake_r], [], [], remaining)
            if self._wake_r in ready:
                return
            if ready:
                chunk = conn.recv(1 << 16)
                if not chunk:
                    if buf.strip() and len(buf) <= MAX_REQUEST_BYTES:
                        yield bytes(buf)
                    return
                buf += chunk

    def _respond(self, line: bytes, peer: tuple[int, int, int]) -> dict:
        pid, uid, gid = peer
        who = f"from uid {uid} pid {pid}"
        try:
            command, args = parse_request(line)
        except ConfigError as exc:
            what = getattr(exc, "command", "request")
            self._report("warning", f"ctl {what} {who}: refused: {exc}")
            return error_reply(exc)
        try:
            reply = self.handler(CtlRequest(command, args, uid, gid, pid))
        except Exception as exc:  # the handler's bug: told to the client, the server lives on
            reply = {"ok": False, "error": f"internal: {type(exc).__name__}: {exc}"[:500]}
        ok = isinstance(reply, dict) and reply.get("ok") is True
        outcome = "accepted" if ok else f"refused: {_reply_error(reply)}"
        self._report("info" if ok else "warning", f"ctl {command} {who}: {outcome}")
        return reply


def _reply_error(reply: Any) -> str:
    if isinstance(reply, dict) and isinstance(reply.get("error"), str):
        return reply["error"][:300]
    return "bad reply from the handler" if not isinstance(reply, dict) else "no error given"


def _shutdown(conn: socket.socket) -> None:
    with contextlib.suppress(OSError):
        conn.shutdown(socket.SHUT_RDWR)


def _send_quietly(conn: socket.socket, data: bytes) -> None:
    with contextlib.suppress(OSError):
        conn.sendall(data)


__all__ = [
    "COMMANDS",
    "MAX_CONNECTIONS",
    "MAX_REQUEST_BYTES",
    "MAX_SET_VALUES",
    "CtlRequest",
    "CtlServer",
    "CtlSocketError",
    "Handler",
    "default_socket_path",
    "parse_request",
]
