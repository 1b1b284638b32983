"""The live view (`--live`): the log's records over the Foxglove WebSocket protocol.

The end-to-end test runs a real `hil sim --wall-clock --live` process and a WebSocket client
on loopback speaking the protocol itself (advertise -> subscribe -> binary message data:
opcode 0x01, u32 subscription id, u64 log time, payload, little-endian), then reads the MCAP
the same run wrote with the mcap library's own reader: every served message is the file's
message for that seq, byte for byte, with its log time, and the served seqs are the
decimation the config asks for. The rest checks the rules (which records are served, the
step, bad options) against closed forms and the server in this process.

foxglove-sdk's server negotiates the subprotocol ``foxglove.sdk.v1`` (the same messages as
``foxglove.websocket.v1``, renamed); the client offers both, as the Foxglove app does.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil.config import LiveConfig, LoggingConfig, load_config
from hil.mcapio import schemas
from hil.mcapio.live import (
    DECIMATED,
    PASSED,
    Decimator,
    LiveServer,
    decimation_step,
    live_options,
    seq_of,
    writer_args,
)
from hil.mcapio.topics import CAN_RX, CAN_TX, CONFIG, CYCLE, EVENTS, PLANT_STATE, STATS, TOPICS
from hil.schema import ConfigError
from tests.stall_tolerant import stall_tolerant, write_config

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

ROOT = Path(__file__).resolve().parent.parent
STABLE = ROOT / "configs" / "ma_hori_stable.yaml"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01
RATE_HZ = 50.0
WANT_CYCLES = 30  # served /hil/cycle records to collect (0.6 s at 50 Hz)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(tmp_path: Path) -> Path:
    d = stall_tolerant(STABLE)  # a loaded CI machine must not FAULT on its stalls here
    d["logging"]["live"] = {"rate_hz": RATE_HZ}
    return write_config(d, tmp_path / "live.yaml")


# --- the protocol, client side ---------------------------------------------------------


async def _connect(port: int, proc: subprocess.Popen, timeout_s: float = 60.0):
    """Connect once the writer's server listens (the sim is up), or fail."""
    t_end = time.monotonic() + timeout_s
    while True:
        assert proc.poll() is None, proc.communicate()
        try:
            return await websockets.connect(
                f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None
            )
        except OSError:
            if time.monotonic() > t_end:
                pytest.fail("the live view never listened")
            await asyncio.sleep(0.05)


async def _channels(ws, want: set[str]) -> dict[str, dict]:
    """Advertised channels by topic, once every topic of ``want`` is advertised."""
    found: dict[str, dict] = {}
    while not want <= found.keys():
        msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
        if msg["op"] == "advertise":
            found.update({c["topic"]: c for c in msg["channels"]})
    return found


def _message_data(frame: bytes) -> tuple[int, int, bytes]:
    """(subscription id, log time ns, payload) of a binary Message Data frame."""
    assert frame[0] == MESSAGE_DATA, frame[:1]
    sub, t = struct.unpack_from("<IQ", frame, 1)
    return sub, t, frame[13:]


async def _collect(port: int, proc: subprocess.Popen) -> tuple[dict, dict[str, list]]:
    ws = await _connect(port, proc)
    try:
        assert ws.subprotocol in SUBPROTOCOLS
        channels = await _channels(ws, {CYCLE, PLANT_STATE})
        subs = {1: CYCLE, 2: PLANT_STATE}
        request = [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": request}))
        got: dict[str, list] = {CYCLE: [], PLANT_STATE: []}
        # both topics: under load the first plant states may come after 30 cycles' worth
        while len(got[CYCLE]) < WANT_CYCLES or len(got[PLANT_STATE]) < WANT_CYCLES // 2:
            frame = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(frame, bytes):
                sub, t, payload = _message_data(frame)
                got[subs[sub]].append((t, payload))
        return channels, got
    finally:
        await ws.close()


def _file_messages(path: Path, topics: list[str]) -> tuple[dict, dict]:
    """By topic: {seq: (log_time, data)} and the schema (name, data), read with the mcap
    library itself."""
    from mcap.reader import make_reader

    by: dict[str, dict] = {t: {} for t in topics}
    schema: dict[str, tuple[str, bytes]] = {}
    with path.open("rb") as f:
        for sch, ch, msg in make_reader(f).iter_messages(topics=topics):
            by[ch.topic][json.loads(msg.data)["seq"]] = (msg.log_time, msg.data)
            schema[ch.topic] = (sch.name, sch.data)
    return by, schema


def test_a_wall_clock_sim_serves_the_files_records_decimated(tmp_path):
    port = free_port()
    cmd = [sys.executable, "-m", "hil", "sim", str(_config(tmp_path)), "--wall-clock", "--arm"]
    cmd += ["--live", "--live-port", str(port), "--duration", "120", "--json", "-q"]
    cmd += ["--ctl-socket", str(tmp_path / "ctl.sock"), "--log-dir", str(tmp_path / "logs")]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        channels, got = asyncio.run(_collect(port, proc))
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["log_complete"], summary
    by, file_schema = _file_messages(Path(summary["log"]), [CYCLE, PLANT_STATE])

    # the log is complete: every cycle from 0 to the last, including after the live ones
    cycles = by[CYCLE]
    served = [json.loads(p)["seq"] for _, p in got[CYCLE]]
    assert max(served) < max(cycles)
    assert summary["log_dropped"] == 0 and len(cycles) == summary["cycles"], summary
    # seqs are deadlines: the ones an overrun skipped have no record, every other one has
    assert max(cycles) + 1 == summary["cycles"] + summary["skipped_cycles"]

    step = round(1.0 / (RATE_HZ * load_config(STABLE).timing.period_s))  # 20 at 1 kHz
    for topic in (CYCLE, PLANT_STATE):
        name, data = file_schema[topic]  # the channel is the file's, schema and all
        assert channels[topic]["schemaName"] == name
        assert channels[topic]["schema"].encode() == data
        assert channels[topic]["encoding"] == "json"
        assert channels[topic]["schemaEncoding"] == "jsonschema"
        seqs = []
        for t, payload in got[topic]:  # the same bytes and log time as the file, by seq
            seqs.append(json.loads(payload)["seq"])
            assert by[topic][seqs[-1]] == (t, payload), (topic, seqs[-1])
        # decimated: from the first served to the last, exactly the file's records whose seq
        # is a multiple of the step (about 1000/rate apart: a deadline an overrun skipped
        # has no record, so the next one is two steps on), each once, in order
        window = range(seqs[0], seqs[-1] + 1)
        assert seqs == [q for q in sorted(by[topic]) if q in window and q % step == 0], topic
    gaps = [b - a for a, b in zip(served, served[1:], strict=False)]
    assert min(gaps) == step and all(g % step == 0 for g in gaps), gaps
    # it moved: armed, the speed follows its setpoint
    speeds = [json.loads(p).get("speed_rad_s") for _, p in got[CYCLE]]
    assert max(s for s in speeds if s is not None) > 1.0, speeds


# --- the rules -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rate_hz", "period_s", "step"),
    [(50, 0.001, 20), (100, 0.001, 10), (1000, 0.001, 1), (5000, 0.001, 1), (30, 0.005, 7)],
)
def test_the_step_is_the_nearest_whole_number_of_cycles(rate_hz, period_s, step):
    assert decimation_step(rate_hz, period_s) == step


def _cycle(seq: int, **more) -> bytes:
    return schemas.encode({"seq": seq, "speed_rad_s": 1.5, "count": 7, **more})


@pytest.mark.parametrize(
    "data",
    [
        _cycle(0),
        _cycle(12345678901),
        schemas.encode({"seq": 40}),
        schemas.encode({"tick": 3, "seq": 60, "sync_seq": 9}),  # not first: parsed
        schemas.encode({"speed_rad_s": float("nan"), "seq": 80}),  # a nonfinite object
        schemas.encode({"tick": 1}),
        schemas.encode({"seq": "12"}),
        b"not json",
    ],
)
def test_seq_of_reads_what_the_json_says(data):
    try:
        want = json.loads(data).get("seq")
    except ValueError:
        want = None
    assert seq_of(data) == (want if type(want) is int else None)


def test_the_decimator_serves_every_step_th_seq_and_whole_event_streams():
    d = Decimator(20)
    for seq in range(0, 200):
        for topic in DECIMATED:
            assert d.keep(topic, _cycle(seq)) is (seq % 20 == 0)
    for topic in PASSED:
        assert all(d.keep(topic, _cycle(seq)) for seq in range(0, 30))
    for topic in (CAN_RX, CAN_TX):  # frames are in the file only
        assert not d.keep(topic, _cycle(0))
    assert set(TOPICS) == DECIMATED | PASSED | {CAN_RX, CAN_TX}
    assert {CONFIG, EVENTS, STATS} == PASSED
    with pytest.raises(ValueError):
        Decimator(0)


def test_a_client_that_never_reads_does_not_block_publishing():
    """The writer must never wait on the server: a subscribed client that reads nothing
    while far more messages than its backlog are published (the call returns; a bounded
    backlog is dropped, not waited for)."""
    server = LiveServer("127.0.0.1", 0, 1)
    done = threading.Event()
    try:

        async def stall() -> None:
            ws = await websockets.connect(
                f"ws://127.0.0.1:{server.port}", subprotocols=SUBPROTOCOLS
            )
            ch = await _channels(ws, {CYCLE})
            sub = [{"id": 1, "channelId": ch[CYCLE]["id"]}]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
            await asyncio.sleep(0.5)  # the subscription is in
            big = [(CYCLE, i, _cycle(i, pad="x" * 4000)) for i in range(200)]

            def flood() -> None:
                for _ in range(250):  # 50 000 messages of 4 kB: 200 MB, never read
                    server.publish(big)
                done.set()

            t = threading.Thread(target=flood, daemon=True)
            t.start()
            t.join(120)  # a hang guard, not a timing assertion
            ws.transport.abort()

        asyncio.run(stall())
        assert done.is_set(), "publish blocked on a client that does not read"
        assert server.published == 50_000 and server.errors == 0
    finally:
        server.stop()


# --- bad options: status 2, nothing opened ----------------------------------------------


def _hil(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_live_in_a_lockstep_sim_is_refused_saying_why(tmp_path):
    r = _hil("sim", str(STABLE), "--live", "--log-dir", str(tmp_path / "logs"), cwd=tmp_path)
    assert r.returncode == 2, r
    assert "--live" in r.stderr and "--wall-clock" in r.stderr
    assert not (tmp_path / "logs").exists() or not list((tmp_path / "logs").iterdir())


def test_a_busy_port_is_refused_naming_the_flag(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = _hil(
            *("sim", str(_config(tmp_path)), "--wall-clock", "--arm", "--duration", "1"),
            *("--live", "--live-port", str(port), "--ctl-socket", str(tmp_path / "c.sock")),
            *("--log-dir", str(tmp_path / "logs")),
            cwd=tmp_path,
        )
    assert r.returncode == 2, r
    assert f"--live-port = {port}" in r.stderr and "cannot listen" in r.stderr
    assert not (tmp_path / "logs").exists() or not list((tmp_path / "logs").iterdir())


class _Args:
    def __init__(self, **kw) -> None:
        self.live = kw.get("live", True)
        self.live_port = kw.get("live_port")
        self.no_log = kw.get("no_log", False)


@pytest.mark.parametrize(
    ("kw", "key", "words"),
    [
        ({"live": False, "live_port": 9000}, "--live-port", "needs --live"),
        ({"live_port": 0}, "--live-port", ">= 1"),
        ({"live_port": 65536}, "--live-port", "<= 65535"),
        ({"no_log": True}, "--live", "needs a log"),
    ],
)
def test_bad_live_options_name_the_flag(kw, key, words):
    with pytest.raises(ConfigError) as e:
        live_options(_Args(**kw), load_config(STABLE))
    assert e.value.key_path == key and words in e.value.allowed


def test_without_foxglove_sdk_live_says_how_to_install_it(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "foxglove" else real(name, *a)
    )
    with pytest.raises(ConfigError) as e:
        live_options(_Args(), load_config(STABLE))
    assert "pip install 'hil-fo[live]'" in e.value.allowed


def test_live_options_carry_the_config_and_the_port_flag():
    cfg = load_config(STABLE)
    port = free_port()
    got = live_options(_Args(live_port=port), cfg)
    assert got == {"host": "127.0.0.1", "port": port, "rate_hz": 50.0, "step": 20, "loopback": True}
    assert live_options(_Args(live=False), cfg) is None


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("::1", True), ("localhost", True), ("0.0.0.0", False)],
)
def test_a_host_other_than_loopback_is_flagged(host, loopback):
    assert writer_args(LiveConfig(host=host), 0.001)["loopback"] is loopback


def test_a_host_that_is_not_an_address_is_refused():
    with pytest.raises(ConfigError) as e:
        LiveConfig(host="example.org")
    assert e.value.key_path == "host"


def test_the_thread_writer_cannot_serve_and_the_writer_process_reports_a_busy_port(tmp_path):
    """The two refusals past the command line: no file is left behind."""
    from hil.mcapio import open_sink

    live = writer_args(LiveConfig(port=free_port()), 0.001)
    with pytest.raises(ConfigError) as e:
        open_sink(tmp_path / "a", LoggingConfig(writer="thread"), live=live)
    assert e.value.key_path == "logging.writer"
    with socket.socket() as busy:  # taken after the command line checked it (a race)
        busy.bind(("127.0.0.1", live["port"]))
        busy.listen()
        with pytest.raises(ConfigError) as e:
            open_sink(tmp_path / "b", LoggingConfig(), live=live)
    assert e.value.key_path == "logging.live.port" and "cannot listen" in e.value.allowed
    assert not list((tmp_path / "b").glob("*.mcap"))
    assert os.path.exists(tmp_path / "b")
