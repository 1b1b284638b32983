"""The control socket (hil/daemon/ctl.py) and `hil ctl` (hil/commands/ctl.py), for real.

Real Unix sockets, a real CtlServer with a small recording handler, `hil ctl` as a real
subprocess against a server in this process. Expected values come from the request itself
or from independent code (the config loader on the same file, the kernel's stat, os.getpid),
never from the server's own output. No wall-clock timing is asserted: waits are on events
with generous bounds, only so that a bug hangs no run.
"""

from __future__ import annotations

import contextlib
import grp
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest

from hil.config import MAX_FILE_BYTES
from hil.daemon.ctl import (
    COMMANDS,
    MAX_CONNECTIONS,
    MAX_REQUEST_BYTES,
    MAX_SET_VALUES,
    CtlRequest,
    CtlServer,
    CtlSocketError,
    default_socket_path,
    parse_request,
)
from hil.schema import REPR_LIMIT, ConfigError
from tests.child_signals import default_stop_signals

ROOT = Path(__file__).resolve().parent.parent
STABLE = ROOT / "configs" / "ma_hori_stable.yaml"
WAIT_S = 20.0  # a bound on waits for events, never a measurement
NOBODY = 65534  # nobody / nogroup
NO_ARGS = tuple(c for c in COMMANDS if c not in ("setpoint", "profile", "set", "reload"))


class Recorder:
    """A handler that records each request and answers from ``replies`` (default ok)."""

    def __init__(self) -> None:
        self.requests: list[CtlRequest] = []
        self.replies: dict[str, object] = {}
        self.events: list[tuple[str, str]] = []
        self.entered = threading.Event()
        self.release = threading.Event()
        self.release.set()

    def __call__(self, req: CtlRequest) -> dict:
        self.requests.append(req)
        if req.command == "arm" and not self.release.is_set():
            self.entered.set()
            self.release.wait(WAIT_S)
        reply = self.replies.get(req.command, {"ok": True})
        if isinstance(reply, BaseException):
            raise reply
        return reply  # type: ignore[return-value]

    def event(self, level: str, message: str) -> None:
        self.events.append((level, message))


class Client:
    """A raw JSON-lines client."""

    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(WAIT_S)
        self.sock.connect(str(path))
        self.file = self.sock.makefile("rb")

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def reply(self) -> dict:
        line = self.file.readline()
        assert line.endswith(b"\n"), f"no reply line: {line[:100]!r}"
        return json.loads(line)

    def ask(self, request: dict | bytes) -> dict:
        data = request if isinstance(request, bytes) else json.dumps(request).encode()
        self.send(data + b"\n")
        return self.reply()

    def at_eof(self) -> bool:
        """The server closed the connection: EOF after whatever it still sent (a last error
        reply to a half-sent request), or a reset (a close with unread data sends RST instead
        of FIN); False if it stays open (the read times out)."""
        try:
            self.file.read()  # to EOF
            return True
        except ConnectionResetError:
            return True
        except TimeoutError:
            return False

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.fixture
def recorder() -> Recorder:
    return Recorder()


@pytest.fixture
def server(tmp_path: Path, recorder: Recorder):
    srv = CtlServer(tmp_path / "run" / "ctl.sock", recorder, on_event=recorder.event)
    srv.start()
    yield srv
    srv.close()


@pytest.fixture
def client(server: CtlServer):
    c = Client(server.path)
    yield c
    c.close()


# --- validation, command by command ---------------------------------------------------------


def _error(line: bytes | dict) -> ConfigError:
    data = line if isinstance(line, bytes) else json.dumps(line).encode()
    with pytest.raises(ConfigError) as info:
        parse_request(data)
    return info.value


@pytest.mark.parametrize("command", NO_ARGS)
def test_a_command_without_arguments_takes_none(command: str) -> None:
    assert parse_request(json.dumps({"cmd": command}).encode()) == (command, {})
    exc = _error({"cmd": command, "value": 3})
    assert exc.key_path == "value" and "unknown key" in str(exc) and "allowed: cmd" in str(exc)


def test_the_command_is_required_and_must_be_known() -> None:
    exc = _error({"value": 1.0})
    assert exc.key_path == "cmd" and "is required" in str(exc)
    exc = _error({"cmd": "stauts"})
    assert exc.key_path == "cmd" and "'stauts'" in str(exc) and "did you mean 'status'" in str(exc)
    for name in COMMANDS:
        assert name in str(exc)
    assert _error({"cmd": 5}).key_path == "cmd"


@pytest.mark.parametrize(
    ("line", "words"),
    [
        (b"not json", "is not JSON"),
        (b"[1, 2]", "must be a JSON object"),
        (b'"status"', "must be a JSON object"),
        (b'{"cmd": "status", "cmd": "estop"}', "duplicate key"),
        (b'{"cmd": "st\xffatus"}', "is not UTF-8"),
        (b"[" * 100_000, "nested too deeply"),
    ],
)
def test_a_line_that_is_not_one_json_object_is_refused(line: bytes, words: str) -> None:
    assert words in str(_error(line))


@pytest.mark.parametrize(
    ("value", "words"),
    [
        ("12", "must be a number"),
        (True, "must be a number"),
        (None, "not null"),
        (1e5 + 1, "<= 100000"),
        (-1e5 - 1, ">= -100000"),
    ],
)
def test_setpoint_needs_a_finite_number_within_the_config_bound(value, words: str) -> None:
    exc = _error({"cmd": "setpoint", "value": value})
    assert exc.key_path == "value" and words in str(exc)


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity", b"1e999"])
def test_non_finite_numbers_are_refused_naming_the_key(literal: bytes) -> None:
    exc = _error(b'{"cmd": "setpoint", "value": ' + literal + b"}")
    assert exc.key_path == "value" and "finite" in str(exc)
    exc = _error(b'{"cmd": "set", "values": {"controller.kp": ' + literal + b"}}")
    assert exc.key_path == "values.controller.kp" and "finite" in str(exc)


def test_setpoint_arguments() -> None:
    assert parse_request(b'{"cmd": "setpoint", "value": 12}') == ("setpoint", {"value": 12.0})
    assert "is required" in str(_error({"cmd": "setpoint"}))
    assert _error({"cmd": "setpoint", "value": 1, "ramp": 2}).key_path == "ramp"


def test_a_bad_value_is_shown_cut_to_80_characters() -> None:
    exc = _error({"cmd": "setpoint", "value": "x" * 500})
    shown = str(exc).split(" = ", 1)[1].split(": must")[0]
    assert len(shown) == REPR_LIMIT and "..." in shown


def test_profile_is_validated_as_the_config_s_setpoint_section() -> None:
    steps = [[0, 1.5], [0.25, -3.0]]
    cmd, args = parse_request(
        json.dumps({"cmd": "profile", "setpoint": {"steps": steps, "ramp_rate_per_s": 40}}).encode()
    )
    assert cmd == "profile"
    assert args["setpoint"]["steps"] == [[float(t), float(v)] for t, v in steps]
    assert args["setpoint"]["ramp_rate_per_s"] == 40
    assert args["setpoint"]["offset_pct"] == 0.0  # the section's default, filled in
    assert _error({"cmd": "profile", "setpoint": [1, 2]}).key_path == "setpoint"
    assert _error({"cmd": "profile", "setpoint": None}).key_path == "setpoint"
    exc = _error({"cmd": "profile", "setpoint": {"steps": [[1, 5]]}})
    assert exc.key_path == "setpoint.steps[0]" and "t_s = 0" in str(exc)
    exc = _error({"cmd": "profile", "setpoint": {"stesp": []}})
    assert exc.key_path == "setpoint.stesp" and "did you mean 'steps'" in str(exc)


def test_set_takes_1_to_64_dotted_keys_with_scalar_values() -> None:
    values = {"controller.kp": 0.6, "limits.anti_windup.type": "clamping", "x.y": None, "a.b": 3}
    assert parse_request(json.dumps({"cmd": "set", "values": values}).encode()) == (
        "set",
        {"values": values},
    )
    many = {f"controller.k{i}": 1.0 for i in range(MAX_SET_VALUES)}
    assert (
        len(parse_request(json.dumps({"cmd": "set", "values": many}).encode())[1]["values"]) == 64
    )
    many["controller.extra"] = 1.0
    assert _error({"cmd": "set", "values": many}).key_path == "values"
    assert _error({"cmd": "set", "values": {}}).key_path == "values"
    assert _error({"cmd": "set", "values": [["controller.kp", 1]]}).key_path == "values"
    for key in ("kp", "controller..kp", "Controller.kp", "controller.kp ", "a." + "b" * 200):
        exc = _error({"cmd": "set", "values": {key: 1}})
        assert exc.key_path == "values" and "dotted config keys" in str(exc), key
    exc = _error({"cmd": "set", "values": {"controller.kp": [1, 2]}})
    assert exc.key_path == "values.controller.kp" and "scalar" in str(exc)


def test_reload_checks_the_text_s_shape_and_hands_it_on() -> None:
    text = STABLE.read_text()
    request = {"cmd": "reload", "config": text, "source": "stable.yaml"}
    assert parse_request(json.dumps(request).encode()) == (
        "reload",
        {"config": text, "source": "stable.yaml"},
    )
    assert parse_request(b'{"cmd": "reload", "config": ""}')[1]["source"] == "<ctl reload>"
    assert _error({"cmd": "reload", "config": 5}).key_path == "config"
    at_limit = "#" * MAX_FILE_BYTES
    assert parse_request(json.dumps({"cmd": "reload", "config": at_limit}).encode())
    assert _error({"cmd": "reload", "config": at_limit + "#"}).key_path == "config"
    assert _error({"cmd": "reload", "config": "é" * (MAX_FILE_BYTES // 2 + 1)}).key_path == "config"
    assert _error({"cmd": "reload", "config": "", "source": "a\nb"}).key_path == "source"
    assert _error({"cmd": "reload", "config": "", "source": ""}).key_path == "source"
    assert _error({"cmd": "reload", "source": "a.yaml"}).key_path == "config"


# --- the server: lines, errors, the handler -------------------------------------------------


def test_requests_reach_the_handler_with_the_peer_and_the_reply_comes_back(
    server: CtlServer, client: Client, recorder: Recorder
) -> None:
    recorder.replies["status"] = {"ok": True, "state": "ready", "speed_rad_s": float("nan")}
    assert client.ask({"cmd": "status"}) == {"ok": True, "state": "ready", "speed_rad_s": None}
    assert client.ask({"cmd": "setpoint", "value": 7}) == {"ok": True}
    req = recorder.requests[-1]
    assert (req.command, req.args) == ("setpoint", {"value": 7.0})
    assert (req.uid, req.gid, req.pid) == (os.geteuid(), os.getegid(), os.getpid())


def test_several_requests_in_one_write_are_answered_in_order(
    client: Client, recorder: Recorder
) -> None:
    recorder.replies = {c: {"ok": True, "c": c} for c in ("arm", "stop", "status")}
    client.send(b'{"cmd": "arm"}\n\n{"cmd": "stop"}\n{"cmd": "status"}')  # last: no newline
    client.sock.shutdown(socket.SHUT_WR)
    assert [client.reply()["c"] for _ in range(3)] == ["arm", "stop", "status"]
    assert client.at_eof()


def test_a_bad_request_gets_an_error_and_the_connection_stays_usable(
    client: Client, recorder: Recorder
) -> None:
    reply = client.ask(b"{nope")
    assert reply["ok"] is False and "is not JSON" in reply["error"]
    reply = client.ask({"cmd": "setpoint", "value": "fast"})
    assert reply == {"ok": False, "key": "value", "error": reply["error"]}
    assert "value = 'fast': must be a number" in reply["error"]
    assert client.ask({"cmd": "status"}) == {"ok": True}
    assert [r.command for r in recorder.requests] == ["status"]


def test_a_line_over_2_mib_is_refused_and_closed_one_at_the_limit_served(client: Client) -> None:
    at_limit = b'{"cmd": "status"}'.ljust(MAX_REQUEST_BYTES)  # JSON allows trailing spaces
    assert client.ask(at_limit) == {"ok": True}
    client.send(b" " * (MAX_REQUEST_BYTES + 1))
    reply = client.reply()
    assert reply["ok"] is False and "longer than 2 MiB" in reply["error"]
    assert client.at_eof()


def test_a_handler_exception_is_an_internal_error_and_the_server_lives_on(
    client: Client, recorder: Recorder
) -> None:
    recorder.replies["estop"] = RuntimeError("bus gone")
    recorder.replies["arm"] = ["not", "a", "dict"]
    recorder.replies["stop"] = {"ok": True, "when": object()}
    assert client.ask({"cmd": "estop"}) == {
        "ok": False,
        "error": "internal: RuntimeError: bus gone",
    }
    reply = client.ask({"cmd": "arm"})
    assert reply["ok"] is False and reply["error"].startswith("internal: bad reply")
    reply = client.ask({"cmd": "stop"})
    assert reply["ok"] is False and reply["error"].startswith("internal: reply not JSON")
    assert client.ask({"cmd": "status"}) == {"ok": True}


def test_every_request_is_an_event_with_the_peer_s_uid_and_pid(
    client: Client, recorder: Recorder
) -> None:
    recorder.replies["arm"] = {"ok": False, "error": "not ready"}
    client.ask({"cmd": "status"})
    client.ask({"cmd": "arm"})
    client.ask({"cmd": "setpoint"})
    client.ask(b"]")
    who = f"from uid {os.geteuid()} pid {os.getpid()}"
    assert recorder.events[0] == ("info", f"ctl status {who}: accepted")
    assert recorder.events[1] == ("warning", f"ctl arm {who}: refused: not ready")
    assert recorder.events[2][0] == "warning"
    assert recorder.events[2][1].startswith(f"ctl setpoint {who}: refused: value")
    assert recorder.events[3][1].startswith(f"ctl request {who}: refused: <request>")


def test_an_event_sink_that_raises_does_not_stop_the_server(tmp_path: Path) -> None:
    def sink(level: str, message: str) -> None:
        raise OSError("log full")

    with CtlServer(tmp_path / "c.sock", lambda r: {"ok": True}, on_event=sink) as srv:
        c = Client(srv.path)
        assert c.ask({"cmd": "status"}) == {"ok": True}
        assert c.ask({"cmd": "status"}) == {"ok": True}
        c.close()


# --- concurrency and close ------------------------------------------------------------------


def test_a_slow_client_and_a_busy_handler_block_nobody_else(
    server: CtlServer, recorder: Recorder
) -> None:
    slow = Client(server.path)
    slow.send(b'{"cmd": ')  # half a request, never finished
    busy = Client(server.path)
    recorder.release.clear()
    busy.send(b'{"cmd": "arm"}\n')
    assert recorder.entered.wait(WAIT_S)  # the handler is now stuck in `arm`
    other = Client(server.path)
    assert other.ask({"cmd": "status"}) == {"ok": True}
    recorder.release.set()
    assert busy.reply() == {"ok": True}
    for c in (slow, busy, other):
        c.close()


def test_at_most_8_connections_at_once(server: CtlServer) -> None:
    clients = [Client(server.path) for _ in range(MAX_CONNECTIONS)]
    for c in clients:
        assert c.ask({"cmd": "status"}) == {"ok": True}  # each is being served
    extra = Client(server.path)
    reply = extra.reply()
    assert reply["ok"] is False and "busy" in reply["error"]
    assert extra.at_eof()
    for c in [*clients, extra]:
        c.close()


def test_close_with_an_idle_client_returns_and_removes_the_socket(server: CtlServer) -> None:
    assert server.serving
    idle = Client(server.path)
    assert idle.ask({"cmd": "status"}) == {"ok": True}  # its thread is waiting for more
    half = Client(server.path)
    half.send(b'{"cmd": "sta')
    done = threading.Event()
    threading.Thread(target=lambda: (server.close(), done.set()), daemon=True).start()
    assert done.wait(WAIT_S), "close() blocked on an idle client"
    assert not server.serving and server.connections == 0
    assert idle.at_eof() and half.at_eof()
    assert not server.path.exists()
    server.close()  # idempotent
    idle.close()
    half.close()


def test_an_idle_connection_is_closed_after_the_idle_timeout(tmp_path: Path) -> None:
    with CtlServer(tmp_path / "c.sock", lambda r: {"ok": True}, idle_timeout_s=0.05) as srv:
        c = Client(srv.path)
        reply = c.reply()  # nothing sent: the server gives up on it
        assert reply["ok"] is False and "no request for 0.05 s" in reply["error"]
        assert c.at_eof()
        c.close()


# --- the socket file: modes, stale and live sockets, paths ----------------------------------


def test_the_socket_is_0600_in_a_new_0700_folder(server: CtlServer) -> None:
    assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o600
    assert stat.S_ISSOCK(os.lstat(server.path).st_mode)
    assert stat.S_IMODE(os.stat(server.path.parent).st_mode) == 0o700


def test_with_a_group_the_socket_is_0660_and_that_group_s(tmp_path: Path) -> None:
    # a group the file would not have anyway (root may chgrp to any; a user to its own)
    others = [g for g in os.getgroups() if g != os.getegid()]
    gid = NOBODY if os.geteuid() == 0 else (others or [os.getegid()])[0]
    group = grp.getgrgid(gid).gr_name
    with CtlServer(tmp_path / "g" / "c.sock", lambda r: {"ok": True}, group=group) as srv:
        st = os.stat(srv.path)
        assert stat.S_IMODE(st.st_mode) == 0o660 and st.st_gid == gid
        folder = os.stat(srv.path.parent)
        assert stat.S_IMODE(folder.st_mode) == 0o750 and folder.st_gid == gid


def test_a_group_that_does_not_exist_is_an_error_at_start(tmp_path: Path) -> None:
    srv = CtlServer(tmp_path / "c.sock", lambda r: {"ok": True}, group="no-such-group-hil")
    with pytest.raises(CtlSocketError, match="no-such-group-hil.*no such group"):
        srv.start()
    assert not (tmp_path / "c.sock").exists()


def test_a_stale_socket_is_removed(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()  # the file stays, nobody listens: a daemon that was killed
    assert stat.S_ISSOCK(os.lstat(path).st_mode)
    with CtlServer(path, lambda r: {"ok": True}) as srv:
        c = Client(srv.path)
        assert c.ask({"cmd": "status"}) == {"ok": True}
        c.close()


def test_a_live_socket_is_refused_and_keeps_working(server: CtlServer) -> None:
    second = CtlServer(server.path, lambda r: {"ok": False, "error": "impostor"})
    with pytest.raises(CtlSocketError, match="another daemon is running") as info:
        second.start()
    assert str(server.path) in str(info.value)
    c = Client(server.path)
    assert c.ask({"cmd": "status"}) == {"ok": True}  # still the first daemon
    c.close()


def test_a_file_that_is_not_a_socket_is_left_alone(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    path.write_text("precious")
    with pytest.raises(CtlSocketError, match="not a socket"):
        CtlServer(path, lambda r: {"ok": True}).start()
    assert path.read_text() == "precious"


def test_a_socket_path_too_long_for_af_unix_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / ("d" * 120) / "c.sock"
    with pytest.raises(CtlSocketError, match="at most 107 bytes"):
        CtlServer(path, lambda r: {"ok": True}).start()
    assert not path.parent.exists()
    fits = Path("/tmp") / ("x" * (107 - len("/tmp/") - len("/c.sock"))) / "c.sock"
    assert len(str(fits)) == 107
    with CtlServer(fits, lambda r: {"ok": True}) as srv:
        assert srv.path.exists()
    fits.parent.rmdir()


def test_a_folder_other_users_could_write_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "open"
    folder.mkdir()
    folder.chmod(0o777)
    with pytest.raises(CtlSocketError, match="writable by others"):
        CtlServer(folder / "c.sock", lambda r: {"ok": True}).start()
    folder.chmod(0o1777)  # sticky, as /tmp: nobody can replace another's file
    with CtlServer(folder / "c.sock", lambda r: {"ok": True}) as srv:
        assert srv.path.exists()


def test_close_leaves_a_later_daemon_s_socket(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    first = CtlServer(path, lambda r: {"ok": True})
    first.start()
    path.unlink()  # e.g. removed by hand; then another daemon binds the name
    with CtlServer(path, lambda r: {"ok": True}):
        first.close()
        assert path.exists()


def test_the_default_socket_path_order(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HIL_CTL_SOCKET", "/x/explicit.sock")
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/hil:/run/other")
    monkeypatch.setenv("XDG_RUNTIME_DIR", "/run/user/1000")
    assert default_socket_path("rig2") == Path("/x/explicit.sock")
    monkeypatch.delenv("HIL_CTL_SOCKET")
    assert default_socket_path("rig2") == Path("/run/hil/rig2.sock")
    assert default_socket_path() == Path("/run/hil/hil.sock")
    monkeypatch.delenv("RUNTIME_DIRECTORY")
    assert default_socket_path() == Path("/run/user/1000/hil/hil.sock")
    monkeypatch.setenv("XDG_RUNTIME_DIR", "relative/dir")  # not absolute: ignored
    assert default_socket_path("a") == Path(f"/tmp/hil-{os.geteuid()}/a.sock")
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert default_socket_path() == Path(f"/tmp/hil-{os.geteuid()}/hil.sock")
    for bad in ("../etc", "a/b", "", ".hidden"):
        with pytest.raises(ConfigError, match="--instance"):
            default_socket_path(bad)


# --- the peer rule (another uid, for real) --------------------------------------------------


@pytest.fixture
def open_dir():
    """A folder any uid can reach (tmp_path's parents are 0700)."""
    if os.geteuid() != 0:
        pytest.skip("needs root: another uid is made with setresuid, which only root may call")
    path = Path(tempfile.mkdtemp(prefix="ctl", dir="/tmp"))
    path.chmod(0o755)
    yield path
    for p in path.iterdir():
        p.unlink()
    path.rmdir()


def _ask_as(uid: int, gid: int, path: Path) -> dict:
    """Connect from a forked child with another uid and gid; its reply, or its error."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: plain syscalls only, then _exit
        try:
            os.close(r)
            os.setgroups([])
            os.setresgid(gid, gid, gid)
            os.setresuid(uid, uid, uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(WAIT_S)
            s.connect(str(path))
            with contextlib.suppress(BrokenPipeError):  # a refused peer's may be closed already
                s.sendall(b'{"cmd": "status"}\n')
            data = b""
            while not data.endswith(b"\n"):
                chunk = s.recv(4096)
                if not chunk:
                    break
                data += chunk
            os.write(w, data or b'{"eof": true}')
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            os.write(w, json.dumps({"child_error": repr(exc)}).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        out = f.read()
    os.waitpid(pid, 0)
    return json.loads(out)


def test_a_peer_with_another_uid_is_refused_before_the_handler(
    open_dir: Path, recorder: Recorder
) -> None:
    with CtlServer(open_dir / "c.sock", recorder, on_event=recorder.event) as srv:
        srv.path.chmod(0o666)  # the mode would let it in: only SO_PEERCRED stands in the way
        reply = _ask_as(NOBODY, NOBODY, srv.path)
    assert reply.get("ok") is False, reply
    assert f"uid {NOBODY} is not the daemon's user" in reply["error"]
    assert recorder.requests == []
    level, message = recorder.events[0]
    assert level == "warning" and message.startswith(f"ctl connection from uid {NOBODY} pid ")


def test_a_member_of_the_group_is_served_another_peer_is_not(
    open_dir: Path, recorder: Recorder
) -> None:
    group = grp.getgrgid(NOBODY).gr_name  # nobody's passwd group; uid 1 (daemon) is not in it
    with CtlServer(open_dir / "c.sock", recorder, group=group) as srv:
        assert _ask_as(1, NOBODY, srv.path) == {"ok": True}  # by its gid; mode 0660 lets it in
        srv.path.chmod(0o666)
        assert _ask_as(NOBODY, 12345, srv.path) == {"ok": True}  # by its passwd entry's group
        reply = _ask_as(1, 1, srv.path)  # neither
    assert [(r.uid, r.gid) for r in recorder.requests] == [(1, NOBODY), (NOBODY, 12345)]
    assert reply["ok"] is False and f"nor in group {group!r}" in reply["error"]


def _supplementary_member() -> tuple[int, int] | None:
    """(uid, gid) of a user listed as a member of group gid that is not its passwd group."""
    import pwd

    for g in grp.getgrall():
        for name in g.gr_mem:
            try:
                user = pwd.getpwnam(name)
            except KeyError:
                continue
            if user.pw_gid != g.gr_gid and user.pw_uid != os.geteuid():
                return user.pw_uid, g.gr_gid
    return None


def test_a_supplementary_member_of_the_group_is_served(open_dir: Path, recorder: Recorder) -> None:
    member = _supplementary_member()
    if member is None:
        pytest.skip("no user on this system is a supplementary member of a group (/etc/group)")
    uid, gid = member
    with CtlServer(open_dir / "c.sock", recorder, group=str(gid)) as srv:
        srv.path.chmod(0o666)
        assert _ask_as(uid, 12345, srv.path) == {"ok": True}  # neither its gid nor passwd's


def test_without_the_mode_s_permission_the_kernel_refuses_first(open_dir: Path) -> None:
    with CtlServer(open_dir / "c.sock", lambda r: {"ok": True}) as srv:
        reply = _ask_as(NOBODY, NOBODY, srv.path)
    assert "PermissionError" in reply["child_error"]


# --- `hil ctl` as a user runs it --------------------------------------------------------------


def _hil_ctl(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", "ctl", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


STATUS = {
    "ok": True,
    "cycles": 1234,
    "stats": {"since_start": {"overruns": 0, "wake_late_p99_ms": 0.25}, "last_10s": {}},
    "cause": None,
    "state": "running",
    "speed_rad_s": float("nan"),
}


def test_hil_ctl_status_human_and_json(server: CtlServer, recorder: Recorder) -> None:
    recorder.replies["status"] = STATUS
    r = _hil_ctl("--socket", str(server.path), "status")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["state", "running"] and lines[1].split() == ["cause", "-"]
    assert len({line.index(line.split()[1]) for line in lines[:3]}) == 1  # one value column
    assert "stats" in lines and "  since_start" in lines
    assert any(line.startswith("    wake_late_p99_ms") and "0.25" in line for line in lines)
    r = _hil_ctl("status", "--json", "--socket", str(server.path))  # options after COMMAND too
    assert r.returncode == 0 and json.loads(r.stdout) == {**STATUS, "speed_rad_s": None}


def test_hil_ctl_exit_status_1_when_refused_or_no_daemon(
    server: CtlServer, recorder: Recorder, tmp_path: Path
) -> None:
    recorder.replies["arm"] = {"ok": False, "error": "rig not ready (no HEARTBEAT)"}
    r = _hil_ctl("--socket", str(server.path), "arm")
    assert r.returncode == 1 and "refused: rig not ready (no HEARTBEAT)" in r.stderr
    missing = tmp_path / "nobody.sock"
    r = _hil_ctl("--socket", str(missing), "status")
    assert r.returncode == 1 and f"no daemon listening at {missing}" in r.stderr
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(missing))
    dead.close()
    r = _hil_ctl("--socket", str(missing), "stop")
    assert r.returncode == 1 and f"no daemon listening at {missing}" in r.stderr
    assert "Traceback" not in r.stderr


def test_hil_ctl_set_sends_yaml_scalars_and_bad_pairs_exit_2(
    server: CtlServer, recorder: Recorder
) -> None:
    r = _hil_ctl(
        "--socket", str(server.path), "set", "controller.kp=0.6", "limits.anti_windup.type=clamping",
        "setpoint.ramp_rate_per_s=null", "controller.memory=20", "logging.frames=false",
        "limits.output_max=1e2", "controller.ki=-2.5E-1", "controller.name=1e2x",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0] == "set: ok"
    assert recorder.requests[-1].args == {
        "values": {
            "controller.kp": 0.6,
            "limits.anti_windup.type": "clamping",
            "setpoint.ramp_rate_per_s": None,
            "controller.memory": 20,
            "logging.frames": False,
            "limits.output_max": 100.0,  # YAML 1.1 alone would send the text "1e2"
            "controller.ki": -0.25,
            "controller.name": "1e2x",
        }
    }
    seen = len(recorder.requests)
    for bad in ("kp=1", "controller.kp", "controller.kp=", "controller.kp=[1, 2]", "a.b=.nan"):
        r = _hil_ctl("--socket", str(server.path), "set", bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr, (bad, r.stderr)
    r = _hil_ctl("--socket", str(server.path), "set", "a.b=1", "a.b=2")
    assert r.returncode == 2 and "given twice" in r.stderr
    assert len(recorder.requests) == seen  # nothing was sent


def test_hil_ctl_setpoint(server: CtlServer, recorder: Recorder) -> None:
    assert _hil_ctl("--socket", str(server.path), "setpoint", "--", "-12.5").returncode == 0
    assert recorder.requests[-1].args == {"value": -12.5}
    for bad in ("fast", "nan", "inf"):
        r = _hil_ctl("--socket", str(server.path), "setpoint", bad)
        assert r.returncode == 2 and "V = " in r.stderr
    recorder.replies["setpoint"] = {"ok": False, "error": "beyond the speed limit 160 rad/s"}
    r = _hil_ctl("--socket", str(server.path), "setpoint", "500")
    assert r.returncode == 1 and "speed limit" in r.stderr


def test_hil_ctl_profile_reads_the_file_and_sends_its_content(
    server: CtlServer, recorder: Recorder, tmp_path: Path
) -> None:
    whole = tmp_path / "whole.yaml"
    whole.write_text("name: x\nsetpoint:\n  steps: [[0, 10], [0.5, 20]]\n  ramp_rate_per_s: 100\n")
    bare = tmp_path / "bare.yaml"
    bare.write_text("steps: [[0, -5]]\n")
    for file, steps in ((whole, ((0.0, 10.0), (0.5, 20.0))), (bare, ((0.0, -5.0),))):
        r = _hil_ctl("--socket", str(server.path), "profile", str(file))
        assert r.returncode == 0, r.stderr
        sent = recorder.requests[-1].args["setpoint"]
        assert tuple(map(tuple, sent["steps"])) == steps
    seen = len(recorder.requests)
    bad = tmp_path / "bad.yaml"
    bad.write_text("setpoint:\n  steps: [[1, 5]]\n")
    r = _hil_ctl("--socket", str(server.path), "profile", str(bad))
    assert r.returncode == 2 and f"{bad}: setpoint.steps[0]" in r.stderr
    r = _hil_ctl("--socket", str(server.path), "profile", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "cannot read" in r.stderr
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    r = _hil_ctl("--socket", str(server.path), "profile", str(big))
    assert r.returncode == 2 and "larger than 1 MiB" in r.stderr
    assert len(recorder.requests) == seen


def test_hil_ctl_reload_sends_the_file_s_text(
    server: CtlServer, recorder: Recorder, tmp_path: Path
) -> None:
    r = _hil_ctl("--socket", str(server.path), "reload", str(STABLE))
    assert r.returncode == 0, r.stderr
    args = recorder.requests[-1].args
    assert args == {"config": STABLE.read_text(), "source": str(STABLE)}
    typo = tmp_path / "typo.yaml"
    typo.write_text("timing: {perod_s: 0.001}\n")
    r = _hil_ctl("--socket", str(server.path), "reload", str(typo))
    assert r.returncode == 2 and f"{typo}: timing.perod_s" in r.stderr
    assert len(recorder.requests) == 1


@pytest.mark.parametrize("command", NO_ARGS)
def test_hil_ctl_commands_without_arguments(
    server: CtlServer, recorder: Recorder, command: str
) -> None:
    r = _hil_ctl("--socket", str(server.path), "--json", command)
    assert r.returncode == 0 and json.loads(r.stdout) == {"ok": True}
    assert [(q.command, q.args) for q in recorder.requests] == [(command, {})]


def test_hil_ctl_usage_errors_exit_2(tmp_path: Path) -> None:
    sock = str(tmp_path / "c.sock")
    for args in (
        ("--socket", sock, "--instance", "a", "status"),
        ("--socket", sock, "--timeout", "0", "status"),
        ("--socket", sock, "--timeout", "nan", "status"),
        ("--instance", "../up", "status"),
        ("--socket", sock, "bogus"),
        ("--socket", "/tmp/" + "x" * 200 + ".sock", "status"),
        ("--socket", sock),
    ):
        r = _hil_ctl(*args)
        assert r.returncode == 2 and "Traceback" not in r.stderr, (args, r.stderr)


def test_hil_ctl_uses_the_default_path_from_the_environment(
    tmp_path: Path, recorder: Recorder
) -> None:
    path = tmp_path / "env.sock"
    with CtlServer(path, recorder):
        env = {**os.environ, "HIL_CTL_SOCKET": str(path)}
        r = subprocess.run(
            [sys.executable, "-m", "hil", "ctl", "status"],
            capture_output=True, text=True, timeout=60, env=env, cwd=ROOT,
        )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert [q.command for q in recorder.requests] == ["status"]


def test_hil_ctl_timeout_when_the_daemon_does_not_answer(
    server: CtlServer, recorder: Recorder
) -> None:
    recorder.release.clear()  # `arm` blocks in the handler until released
    r = _hil_ctl("--socket", str(server.path), "--timeout", "0.2", "arm")
    recorder.release.set()
    assert r.returncode == 1 and "no reply from the daemon" in r.stderr


def test_hil_ctl_watch_polls_until_ctrl_c(server: CtlServer, recorder: Recorder) -> None:
    recorder.replies["status"] = {"ok": True, "state": "running", "cycles": 5}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "ctl", "--socket", str(server.path), "--json", "watch"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
        preexec_fn=default_stop_signals,  # the SIGINT below must reach it as Ctrl-C
    )  # fmt: skip
    try:
        first = json.loads(proc.stdout.readline())
        second = json.loads(proc.stdout.readline())
        proc.send_signal(signal.SIGINT)
        assert proc.wait(WAIT_S) == 0
    finally:
        proc.kill()
        proc.wait()
    assert first == second == recorder.replies["status"]
    assert all(q.command == "status" for q in recorder.requests) and len(recorder.requests) >= 2


def test_hil_ctl_shows_a_refusal_sent_before_it_could_write(tmp_path: Path) -> None:
    # max_connections=0: every connection is answered "busy" and closed at once, so the
    # client's write may meet a closed socket; the reply is there to read all the same
    with CtlServer(tmp_path / "c.sock", lambda r: {"ok": True}, max_connections=0) as srv:
        for _ in range(3):
            r = _hil_ctl("--socket", str(srv.path), "status")
            assert r.returncode == 1 and "refused: busy" in r.stderr, r.stderr
