"""Fuzzing the control socket: malformed, oversized and out-of-range requests are refused,
and the daemon is unaffected.

Every request here is built to be wrong in a way this file knows independently of the
server (a strategy adds one named defect to an otherwise valid request, or produces bytes
that an independent check, ``json.loads`` and the documented command table, says are no
request), so the oracle is the construction, never the server's own output:

- against an in-process :class:`CtlServer` with a recording handler: each reply is
  ``ok: false`` with an error naming the injected key, the handler never saw a request,
  and the connection still answers ``status``;
- against a real daemon (`hil sim --wall-clock --ctl-socket`, a process of its own, not
  armed): the same refusal (the handler's own refusals too: a setpoint beyond
  ``limits.speed_max_rad_s``, a `set` of a key that does not exist or that loosens a
  limit, a reload that is no config), then on the same connection ``status`` answers with
  the state, the config revision and the setpoint as before, and the loop's cycle count
  goes on advancing.

Settings from tests/fuzz_settings.py (derandomised in CI; ``HYPOTHESIS_PROFILE=long``, as
`make soak` runs it, takes 10 000 examples per input).
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from hil.config import MAX_SPEED_RAD_S
from hil.daemon.ctl import (
    COMMANDS,
    MAX_REQUEST_BYTES,
    MAX_SET_KEY_CHARS,
    MAX_SET_VALUES,
    MAX_SOURCE_CHARS,
    CtlServer,
)
from hil.schema import MAX_STRING
from tests.fuzz_settings import fuzz
from tests.test_ctl import Client, Recorder

ROOT = Path(__file__).resolve().parent.parent
NO_ARGS = tuple(c for c in COMMANDS if c not in ("setpoint", "profile", "set", "reload"))
SPEED_MAX = 200.0  # the daemon's limits.speed_max_rad_s (its config below)
LONG = 10_000  # examples per input under HYPOTHESIS_PROFILE=long (`make soak`)
WAIT_S = 60.0  # a bound on waits for the daemon, never a measurement

# --- requests known to be wrong, each with the key its refusal must name ------------------

#: JSON values of every kind (the wrong type for some argument or other)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=8,
)
#: argument names no command takes
unknown_keys = st.text(min_size=1, max_size=60).filter(
    lambda k: k not in ("cmd", "value", "setpoint", "values", "config", "source")
)
#: a non-finite number as JSON text (json.dumps cannot write them: they are spliced in)
NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e999", "-1e999")


def _line(obj: dict) -> bytes:
    return json.dumps(obj).encode()


@st.composite
def unknown_argument(draw) -> tuple[bytes, str]:
    """A valid command with one argument it does not take."""
    cmd = draw(st.sampled_from(COMMANDS))
    key = draw(unknown_keys)
    base = {
        "setpoint": {"value": 1.0},
        "profile": {"setpoint": {}},
        "set": {"values": {"controller.kp": 0.5}},
        "reload": {"config": "x: 1"},
    }.get(cmd, {})
    shown = key if len(key) <= 40 else key[:37] + "..."
    return _line({"cmd": cmd, **base, key: draw(json_values)}), shown


@st.composite
def bad_command(draw) -> tuple[bytes, str]:
    """``cmd`` missing, of the wrong type or not a command."""
    kind = draw(st.sampled_from(["missing", "value"]))
    if kind == "missing":
        return _line({"value": draw(json_values)}), "cmd"
    cmd = draw(json_values)
    assume(not (isinstance(cmd, str) and cmd in COMMANDS))
    assume(cmd is not None)  # null is "missing", also key cmd
    return _line({"cmd": cmd}), "cmd"


@st.composite
def bad_setpoint(draw) -> tuple[bytes, str]:
    """``setpoint`` with its value missing, not a number, non-finite or beyond the bound."""
    kind = draw(st.sampled_from(["missing", "type", "nonfinite", "range"]))
    if kind == "missing":
        return _line({"cmd": "setpoint"}), "value"
    if kind == "type":
        v = draw(json_values)
        assume(isinstance(v, bool) or not isinstance(v, int | float))
        return _line({"cmd": "setpoint", "value": v}), "value"
    if kind == "nonfinite":
        lit = draw(st.sampled_from(NON_FINITE))
        return b'{"cmd": "setpoint", "value": ' + lit.encode() + b"}", "value"
    big = draw(st.floats(min_value=MAX_SPEED_RAD_S, exclude_min=True, allow_infinity=False))
    return _line({"cmd": "setpoint", "value": draw(st.sampled_from([big, -big]))}), "value"


good_set_key = st.from_regex(r"[a-z_][a-z0-9_]{0,8}(\.[a-z_][a-z0-9_]{0,8}){1,2}", fullmatch=True)


@st.composite
def bad_set(draw) -> tuple[bytes, str]:
    """``set`` with values not a mapping, empty, too many, a bad key or a bad value."""
    kind = draw(
        st.sampled_from(
            ["type", "empty", "many", "key", "long_key", "value", "nonfinite", "long_string"]
        )
    )
    if kind == "type":
        v = draw(json_values)
        assume(not isinstance(v, dict))
        return _line({"cmd": "set", "values": v}), "values"
    if kind == "empty":
        return _line({"cmd": "set", "values": {}}), "values"
    if kind == "many":
        n = draw(st.integers(MAX_SET_VALUES + 1, 2 * MAX_SET_VALUES))
        return _line({"cmd": "set", "values": {f"controller.k{i}": 1 for i in range(n)}}), "values"
    if kind == "key":
        key = draw(st.text(max_size=30))
        assume(not _is_dotted_key(key))
        return _line({"cmd": "set", "values": {key: 1.0}}), "values"
    if kind == "long_key":
        word = "a" * draw(st.integers(MAX_SET_KEY_CHARS, MAX_SET_KEY_CHARS + 50))
        return _line({"cmd": "set", "values": {f"controller.{word}": 1.0}}), "values"
    key = draw(good_set_key)
    if kind == "value":
        v = draw(json_values)
        assume(isinstance(v, list | dict))
        return _line({"cmd": "set", "values": {key: v}}), f"values.{key}"
    if kind == "nonfinite":
        lit = draw(st.sampled_from(NON_FINITE)).encode()
        return b'{"cmd": "set", "values": {"' + key.encode() + b'": ' + lit + b"}}", f"values.{key}"
    s = "x" * draw(st.integers(MAX_STRING + 1, MAX_STRING + 100))
    return _line({"cmd": "set", "values": {key: s}}), f"values.{key}"


def _is_dotted_key(key: str) -> bool:
    """The documented key rule, written here again: lower-case words joined by dots."""
    words = key.split(".")
    ok = all(w and (w[0].isascii() and (w[0].islower() or w[0] == "_")) for w in words)
    chars = set("abcdefghijklmnopqrstuvwxyz0123456789_.")
    return len(words) >= 2 and ok and set(key) <= chars and len(key) <= MAX_SET_KEY_CHARS


@st.composite
def bad_profile(draw) -> tuple[bytes, str]:
    """``profile`` with a setpoint section that is not a mapping or has an unknown key."""
    if draw(st.booleans()):
        v = draw(json_values)
        assume(not isinstance(v, dict))
        return _line({"cmd": "profile", "setpoint": v}), "setpoint"
    key = draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
    assume(key not in ("steps", "ramp_rate_per_s", "offset_pct", "unit"))
    return _line({"cmd": "profile", "setpoint": {key: 1}}), f"setpoint.{key}"


@st.composite
def bad_reload(draw) -> tuple[bytes, str]:
    """``reload`` with a config that is not text, or a source that is empty, too long or
    not printable."""
    kind = draw(st.sampled_from(["config", "source_type", "source"]))
    if kind == "config":
        v = draw(json_values)
        assume(not isinstance(v, str))
        return _line({"cmd": "reload", "config": v}), "config"
    if kind == "source_type":
        v = draw(json_values)
        assume(not isinstance(v, str))
        return _line({"cmd": "reload", "config": "x: 1", "source": v}), "source"
    src = draw(
        st.just("")
        | st.text(min_size=MAX_SOURCE_CHARS + 1, max_size=MAX_SOURCE_CHARS + 20)
        | st.text(min_size=1, max_size=20).filter(lambda s: not s.isprintable())
    )
    return _line({"cmd": "reload", "config": "x: 1", "source": src}), "source"


def _no_request(line: bytes) -> bool:
    """Independently: these bytes are no JSON object at all (not UTF-8, not JSON, or
    another JSON value); a line of whitespace only is skipped, not answered."""
    if not line.strip() or b"\n" in line:
        return False
    try:
        data = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return True
    return not isinstance(data, dict)


#: bytes that are no request: random bytes, JSON values that are not objects, duplicate keys,
#: nesting deeper than the parser goes
garbage = st.one_of(
    st.binary(min_size=1, max_size=200).filter(_no_request).map(lambda b: (b, "<request>")),
    json_values.filter(lambda v: not isinstance(v, dict)).map(
        lambda v: (json.dumps(v).encode(), "<request>")
    ),
    st.sampled_from(COMMANDS).map(lambda c: (f'{{"cmd": "{c}", "cmd": "{c}"}}'.encode(), "cmd")),
    st.integers(100_000, 200_000).map(lambda n: (b"[" * n + b"]" * n, "<request>")),
)

#: every request the server itself refuses, with the key its error names
server_refused = st.one_of(
    garbage,
    bad_command(),
    unknown_argument(),
    bad_setpoint(),
    bad_set(),
    bad_profile(),
    bad_reload(),
)


@st.composite
def handler_refused(draw) -> bytes:
    """Well-formed requests the daemon's handler refuses: out of its config's range, a key
    it has not, a limit loosened, a text that is no config."""
    kind = draw(st.sampled_from(["speed", "profile_speed", "unknown_key", "loosen", "reload"]))
    if kind == "speed":
        v = draw(st.floats(min_value=SPEED_MAX, max_value=MAX_SPEED_RAD_S, exclude_min=True))
        return _line({"cmd": "setpoint", "value": draw(st.sampled_from([v, -v]))})
    if kind == "profile_speed":
        v = draw(st.floats(min_value=SPEED_MAX, max_value=MAX_SPEED_RAD_S, exclude_min=True))
        return _line({"cmd": "profile", "setpoint": {"steps": [[0.0, 10.0], [0.5, v]]}})
    if kind == "unknown_key":
        key = draw(good_set_key)
        assume(not key.startswith(("controller.", "limits.")))
        return _line({"cmd": "set", "values": {key: 1.0}})
    if kind == "loosen":
        return _line(
            {
                "cmd": "set",
                "values": {"limits.output_max": draw(st.floats(min_value=3.85, max_value=1e6))},
            }
        )
    text = draw(st.text(max_size=200))
    return _line({"cmd": "reload", "config": text + "\nnot_a_key: 1\n", "source": "fuzz.yaml"})


def _refused(reply: dict, key: str | None) -> None:
    assert reply["ok"] is False, reply
    assert isinstance(reply["error"], str) and reply["error"], reply
    if key is not None:
        assert reply.get("key") == key, (reply, key)


# --- the in-process server ----------------------------------------------------------------


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> Iterator[tuple[Client, Recorder]]:
    recorder = Recorder()
    srv = CtlServer(tmp_path_factory.mktemp("ctl") / "ctl.sock", recorder, on_event=recorder.event)
    srv.start()
    client = Client(srv.path)
    try:
        yield client, recorder
    finally:
        client.close()
        srv.close()


@fuzz(300, long=LONG)
@given(case=server_refused)
def test_the_server_refuses_each_bad_request_before_the_handler(served, case) -> None:
    client, recorder = served
    line, key = case
    before = len(recorder.requests)
    _refused(client.ask(line), key)
    assert len(recorder.requests) == before  # the handler never saw it
    assert client.ask({"cmd": "status"})["ok"] is True  # the connection still serves
    assert recorder.requests[-1].command == "status"


def test_a_line_over_the_limit_is_refused_and_the_server_goes_on(served) -> None:
    client, recorder = served
    big = Client(Path(client.sock.getpeername()))
    try:
        big.send(b'{"cmd": "status", "pad": "' + b"x" * (MAX_REQUEST_BYTES + 10) + b'"}\n')
        reply = big.reply()
        assert reply["ok"] is False and "MiB" in reply["error"], reply
        assert big.at_eof()  # that connection is closed ...
    finally:
        big.close()
    assert client.ask({"cmd": "status"})["ok"] is True  # ... the others are not


# --- a real daemon ------------------------------------------------------------------------


def _daemon_config(tmp_path: Path) -> Path:
    import yaml

    from hil.config import config_to_dict, load_config

    d = config_to_dict(load_config(ROOT / "configs" / "ma_hori_stable.yaml"))
    # 200 Hz, generous miss and watchdog limits: a loaded machine must not FAULT here
    d["timing"].update(period_s=0.005, encoder_timeout_s=0.004, max_missed_cycles=100_000)
    d["rig"].update(watchdog_s=30.0, sync_timeout_s=30.0)
    d["operation"].update(rig_heartbeat_timeout_s=30.0)
    d["limits"].update(speed_max_rad_s=SPEED_MAX)
    d["setpoint"]["steps"] = [[0.0, 40.0]]
    path = tmp_path / "fuzz.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


class Daemon:
    """`hil sim --wall-clock --ctl-socket` as a process, not armed, and a client of it."""

    def __init__(self, tmp_path: Path) -> None:
        self.sock = tmp_path / "ctl.sock"
        cmd = [sys.executable, "-m", "hil", "sim", str(_daemon_config(tmp_path)), "--wall-clock"]
        cmd += ["--ctl-socket", str(self.sock), "--duration", "3600", "--no-log", "--json", "-q"]
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        t_end = time.monotonic() + WAIT_S
        while not self.sock.exists():
            assert self.proc.poll() is None, self.proc.communicate()
            assert time.monotonic() < t_end, "no control socket"
            time.sleep(0.05)
        self.client = Client(self.sock)
        self.wait_for(lambda s: s["state"] == "ready")

    def status(self) -> dict:
        reply = self.client.ask({"cmd": "status"})
        assert reply["ok"] is True, reply
        return reply

    def wait_for(self, cond) -> dict:
        t_end = time.monotonic() + WAIT_S
        while not cond(s := self.status()):
            assert time.monotonic() < t_end, s
            time.sleep(0.02)
        return s

    def close(self) -> None:
        self.client.close()
        self.proc.terminate()
        try:
            self.proc.communicate(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()


@pytest.fixture(scope="module")
def daemon(tmp_path_factory) -> Iterator[Daemon]:
    d = Daemon(tmp_path_factory.mktemp("daemon"))
    try:
        yield d
    finally:
        d.close()


def _unchanged(d: Daemon, before: dict) -> dict:
    """Status answers on the same connection; nothing a refused request could change did."""
    now = d.status()
    for key in ("state", "cause", "config_revision", "setpoint_rad_s", "armed", "pid"):
        assert now[key] == before[key], (key, before[key], now[key])
    assert now["cycles"] >= before["cycles"]
    return now


def _assert_advancing(d: Daemon, before: dict) -> None:
    d.wait_for(lambda s: s["cycles"] > before["cycles"])
    assert d.proc.poll() is None


@fuzz(150, long=LONG)
@given(case=server_refused)
def test_a_real_daemon_refuses_each_bad_request_and_runs_on(daemon, case) -> None:
    line, key = case
    before = daemon.status()
    _refused(daemon.client.ask(line), key)
    _unchanged(daemon, before)


@fuzz(150, long=LONG)
@given(line=handler_refused())
def test_a_real_daemon_refuses_what_its_config_forbids_and_runs_on(daemon, line) -> None:
    before = daemon.status()
    _refused(daemon.client.ask(line), None)
    _unchanged(daemon, before)


def test_the_real_daemon_s_loop_went_on_through_the_fuzzing(daemon) -> None:
    """After the fuzz tests above (module order), the loop still counts cycles, and an
    oversized line closes only its own connection."""
    before = daemon.status()
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.settimeout(WAIT_S)
    try:
        raw.connect(str(daemon.sock))
        with raw.makefile("rb") as f:
            pad = b"x" * (MAX_REQUEST_BYTES + 10)
            with contextlib.suppress(BrokenPipeError):  # closed once past the limit
                raw.sendall(b'{"cmd": "arm", "pad": "' + pad + b'"}\n')
            reply = json.loads(f.readline())
        assert reply["ok"] is False and "MiB" in reply["error"], reply
    finally:
        raw.close()
    after = _unchanged(daemon, before)
    assert after["state"] == "ready"  # the oversized `arm` did not arm it
    _assert_advancing(daemon, after)
    assert math.isfinite(after["speed_rad_s"] or 0.0)
