"""`hil replay --bus` (hil/replay/play.py) on python-can's virtual bus.

A receiver on the same virtual channel must get exactly the selected frames, in the log's
order, with the log's bytes; refused replays exit 2 and send nothing. The ids a replay may
send without --force are taken here from the DBC text itself (its ``BO_`` lines and node
addressing), not from drivers.protocol, and expected frames from the log's records read
straight through LogReader.

Timing on the real clock is checked loosely (no trend in the lateness, see
``DRIFT_TOLERANCE_S``); that the schedule is absolute (no drift) is checked exactly on a fake
clock whose sleeps overshoot and whose sends cost time.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

from hil.mcapio.can_plugin import frame_record
from hil.mcapio.filewriter import McapFile
from hil.mcapio.reader import LogReader
from hil.replay import play
from hil.replay.play import (
    LATE_US,
    SPIN_NS,
    Pacer,
    Plan,
    PlayOptions,
    add_play_arguments,
    nearest_rank,
    play_main,
)
from hil.replay.window import Window, add_window_arguments, open_run

ROOT = Path(__file__).resolve().parent.parent
DBC = (ROOT / "drivers" / "rig.dbc").read_text()
#: name -> id as the DBC file writes them (node 1, id base 0x100: its HilNodeId/HilIdBase)
DBC_IDS = {m[1]: int(m[0]) for m in re.findall(r"^BO_ (\d+) (\w+):", DBC, re.M)}
NODE_ADDRESSED = {int(i) for i in re.findall(r'^BA_ "HilNodeAddressed" BO_ (\d+) 1;', DBC, re.M)}
SYNC, COMMAND, ENCODER = DBC_IDS["SYNC"], DBC_IDS["COMMAND"], DBC_IDS["ENCODER"]
DAEMON_HB = DBC_IDS["DAEMON_HEARTBEAT"]

#: On the real clock, each frame's lateness is e_i = arrival_i - logged_offset_i / rate, up to
#: a constant. A sleep-then-spin wait makes it a few us on an idle machine, but this machine
#: (2 cores, ~8 sessions, load averages of 10 seen) delays wake-ups by 1-3 ms for most frames
#: and by tens of ms for some. That noise does not trend, so the medians of e over the first
#: and the second half of the replay agree within this; a replay that ignored --rate 2 is off
#: by a quarter of the span between them (~150 ms here), one that ignored the gaps by the span.
DRIFT_TOLERANCE_S = 10e-3


def expected_id(name: str, node_id: int, id_base: int) -> int:
    """The DBC's id re-addressed: ``id - 0x100 (- 1 if node addressed) + base (+ node)``."""
    ident = DBC_IDS[name]
    node = (node_id - 1) if ident in NODE_ADDRESSED else 0
    return ident - 0x100 + id_base + node


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_window_arguments(p)
    add_play_arguments(p)
    return p


def run(log: Path, *argv: str) -> int:
    args = parser().parse_args(list(argv))
    return play_main(args, open_run(log), Window.from_args(args))


class Receiver:
    """A python-can virtual bus on ``channel``, opened before the replay starts."""

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="virtual", channel=channel)

    def drain(self) -> list[can.Message]:
        out = []
        while (m := self.bus.recv(timeout=0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def rx(request):
    r = Receiver(f"replay-{request.node.name}")
    yield r
    r.close()


def _config(node_id: int = 1, id_base: int = 0x100) -> dict:
    return {"revision": 0, "config": {"bus": {"node_id": node_id, "id_base": id_base}}, "seq": 0}


def write_log(
    path: Path,
    frames: list[tuple[str, int, int, bytes]],
    *,
    config: dict | None = None,
    extended: frozenset[int] = frozenset(),
) -> Path:
    """A log of (topic, log time ns, id, data) frames, with a /hil/config record first."""
    with open(path, "xb") as f:
        mf = McapFile(f)
        if config is not None:
            mf.write("/hil/config", config, 0)
        for topic, t, ident, data in frames:
            msg = can.Message(
                arbitration_id=ident, data=data, is_extended_id=ident in extended, timestamp=1.0
            )
            rec = frame_record(msg, "tx" if topic == "/can/tx" else "rx")
            rec["channel"] = "can0"  # a replay must never send to the recorded channel
            mf.write(topic, rec, t)
        mf.finish()
    return path


def mixed_frames(n: int = 30, seed: int = 1) -> list[tuple[str, int, int, bytes]]:
    """SYNC/COMMAND/DAEMON_HEARTBEAT on /can/tx, ENCODER on /can/rx, gaps 4..20 ms."""
    rng = np.random.default_rng(seed)
    t = 1_000_000_000
    out = []
    for i in range(n):
        t += int(rng.choice([4, 7, 12, 20])) * 1_000_000
        kind = i % 4
        topic, ident = [
            ("/can/tx", SYNC),
            ("/can/rx", ENCODER),
            ("/can/tx", COMMAND),
            ("/can/tx", DAEMON_HB),
        ][kind]
        out.append((topic, t, ident, bytes(rng.integers(0, 256, 8 if kind < 3 else 2).tolist())))
    return out


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("simlog")
    subprocess.run(
        [sys.executable, "-m", "hil", "sim", "--duration", "0.25", "--log-dir", str(d), "-q"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    (log,) = d.glob("*.mcap")
    return log


def frames_of(got: list[can.Message]) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in got]


# ---- what is sent ------------------------------------------------------------------------


def test_default_is_the_daemons_own_frames_but_command(sim_log, rx) -> None:
    logged = [r for r in LogReader(sim_log).records("/can/tx")]
    want = [
        (r["arbitration_id"], bytes(r["data"])) for r in logged if r["arbitration_id"] != COMMAND
    ]
    assert {i for i, _ in want} == {SYNC, DAEMON_HB}  # the log holds what the rule is about
    assert any(r["arbitration_id"] == COMMAND for r in logged)
    assert run(sim_log, "--bus", f"virtual:{_chan(rx)}") == 0
    assert frames_of(rx.drain()) == want


def test_every_chosen_frame_in_order_with_bytes_and_json_counts(tmp_path, rx, capsys) -> None:
    frames = mixed_frames()
    log = write_log(tmp_path / "m.mcap", frames, config=_config())
    chan = _chan(rx)
    assert run(log, "--bus", f"virtual:{chan}", "--ids", "SYNC,0x131,121", "--force", "--json") == 0
    got = rx.drain()
    want = [(i, d) for _, _, i, d in frames if i in (SYNC, COMMAND, ENCODER)]
    assert frames_of(got) == want
    out = _json(capsys)
    assert out["frames_sent"] == len(want)
    assert out["per_id"] == {f"{i:#x}": n for i, n in sorted(Counter(i for i, _ in want).items())}
    assert out["names"][f"{COMMAND:#x}"] == "COMMAND"


def _chan(rx: Receiver) -> str:
    return rx.bus.channel_id


def _json(capsys) -> dict:
    import json

    return json.loads(capsys.readouterr().out)


def test_receivers_get_the_default_selection_from_a_sim_log(sim_log, rx) -> None:
    logged = list(LogReader(sim_log).records("/can/tx"))
    want = [
        (r["arbitration_id"], bytes(r["data"])) for r in logged if r["arbitration_id"] != COMMAND
    ]
    assert run(sim_log, "--bus", f"virtual:{_chan(rx)}", "--ignore-timing", "-q") == 0
    assert frames_of(rx.drain()) == want


def test_window_and_topics_choose_the_frames(tmp_path, rx) -> None:
    frames = mixed_frames(40)
    log = write_log(tmp_path / "w.mcap", frames, config=_config())

    lo, hi = 1.1, 1.3  # s from the config record at log time 0 (frames from 1 s on)
    args = ["--bus", f"virtual:{_chan(rx)}", "--ignore-timing", "--start", str(lo), "--end"]
    assert run(log, *args, str(hi), "--ids", "SYNC,DAEMON_HEARTBEAT", "--topics", "/can/tx") == 0
    want = [(i, d) for _, t, i, d in frames if lo * 1e9 <= t <= hi * 1e9 and i in (SYNC, DAEMON_HB)]
    assert want and len(want) < len(frames) // 2
    assert frames_of(rx.drain()) == want


def test_loops_repeat_the_selection(tmp_path, rx) -> None:
    frames = mixed_frames(12)
    log = write_log(tmp_path / "l.mcap", frames, config=_config())
    assert run(log, "--bus", f"virtual:{_chan(rx)}", "--loop", "3", "--ignore-timing") == 0
    once = [(i, d) for topic, _, i, d in frames if topic == "/can/tx" and i != COMMAND]
    assert frames_of(rx.drain()) == once * 3


def test_the_read_ahead_thread_gives_the_same_frames(tmp_path, rx, monkeypatch) -> None:
    frames = mixed_frames(50)
    log = write_log(tmp_path / "r.mcap", frames, config=_config())
    monkeypatch.setattr(play, "CACHE_FRAMES", 0)  # never held in memory: read while sending
    assert (
        run(
            log,
            "--bus",
            f"virtual:{_chan(rx)}",
            "--ids",
            "SYNC,DAEMON_HEARTBEAT",
            "--loop",
            "2",
            "--rate",
            "20",
        )
        == 0
    )
    once = [(i, d) for _, _, i, d in frames if i in (SYNC, DAEMON_HB)]
    assert frames_of(rx.drain()) == once * 2


def test_read_ahead_raises_the_readers_error_in_the_caller() -> None:
    def source():
        yield 1
        raise OSError("disk gone")

    it = iter(play.ReadAhead(source(), lambda: False))
    assert next(it) == 1
    with pytest.raises(OSError, match="disk gone"):
        next(it)


def test_another_address_moves_the_safe_ids(tmp_path, rx, capsys) -> None:
    node, base = 3, 0x200
    sync, command = expected_id("SYNC", node, base), expected_id("COMMAND", node, base)
    frames = [
        ("/can/tx", 10**9 + k * 10**6, sync if k % 2 else command, bytes([k])) for k in range(6)
    ]
    log = write_log(tmp_path / "a.mcap", frames, config=_config(node, base))
    assert run(log, "--bus", f"virtual:{_chan(rx)}", "--ignore-timing") == 0
    assert frames_of(rx.drain()) == [(i, d) for _, _, i, d in frames if i == sync]
    capsys.readouterr()
    assert run(log, "--bus", f"virtual:{_chan(rx)}", "--ids", f"{command:x}") == 2
    assert f"{command:#x} COMMAND" in capsys.readouterr().err
    assert rx.drain() == []


# ---- refused: exit 2, nothing sent -------------------------------------------------------

REFUSED = [
    (["--ids", f"{COMMAND:#x}"], "COMMAND: it drives the rig's motor"),
    (["--ids", "COMMAND,SYNC"], "COMMAND: it drives the rig's motor"),
    (["--ids", f"{ENCODER:#x}"], "the rig's"),
    (["--topics", "/can/rx,/can/tx"], "the rig's"),
    (["--ids", "zz"], "--ids = 'zz'"),
    (["--ids", ","], "--ids"),
    (["--rate", "0"], "--rate = 0.0"),
    (["--rate", "nan"], "--rate"),
    (["--rate", "-2"], "--rate"),
    (["--rate", "2", "--ignore-timing"], "--ignore-timing"),
    (["--loop", "-1"], "--loop = -1"),
    (["--spin-us", "-1"], "--spin-us = -1"),
    (["--spin-us", "20000"], "--spin-us = 20000"),
    (["--topics", "/hil/cycle"], "names no frame topic"),
    (["--start", "1000"], "no frame to send"),
]


@pytest.mark.parametrize(("extra", "says"), REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_refused_exits_2_and_sends_nothing(tmp_path, rx, capsys, extra, says) -> None:
    log = write_log(tmp_path / "x.mcap", mixed_frames(8), config=_config())
    assert run(log, "--bus", f"virtual:{_chan(rx)}", *extra) == 2
    err = capsys.readouterr().err
    assert "refused" in err and says in err, err
    assert rx.drain() == []


BUSES = [
    (["--bus", "virtual"], "INTERFACE:CHANNEL"),
    (["--bus", ":vcan0"], "INTERFACE:CHANNEL"),
    (["--bus", "socketcan:can0"], "needs --force"),
    (["--bus", "socketcan:vcan0x", "--ids", f"{COMMAND:#x}"], "COMMAND"),
    (["--bus", "pcan:PCAN_USBBUS1"], "needs --force"),
    (["--bus", "udp_multicast:239.74.163.2", "--force"], "also with --force"),
    (["--bus", "UDP_MULTICAST:x", "--force"], "also with --force"),
]


@pytest.mark.parametrize(("argv", "says"), BUSES, ids=[" ".join(a) for a, _ in BUSES])
def test_buses_that_are_refused_before_anything_opens(
    tmp_path, capsys, argv, says, monkeypatch
) -> None:
    log = write_log(tmp_path / "b.mcap", mixed_frames(8), config=_config())

    def no_bus(**kw):
        raise AssertionError(f"a bus was opened: {kw}")

    monkeypatch.setattr("drivers.bus.open_bus", no_bus)
    assert run(log, *argv) == 2
    err = capsys.readouterr().err
    assert "refused" in err and says in err, err


def test_a_log_without_config_needs_force(tmp_path, rx, capsys) -> None:
    frames = mixed_frames(8)
    log = write_log(tmp_path / "n.mcap", frames)  # no /hil/config: nobody's ids are known
    assert run(log, "--bus", f"virtual:{_chan(rx)}") == 2
    assert "no /hil/config" in capsys.readouterr().err
    assert rx.drain() == []
    assert run(log, "--bus", f"virtual:{_chan(rx)}", "--force", "--ignore-timing") == 0
    # --force lifts the safety rule, not the default choice: /can/tx without COMMAND... which
    # is not known here, so every /can/tx frame
    assert frames_of(rx.drain()) == [(i, d) for topic, _, i, d in frames if topic == "/can/tx"]


def test_an_extended_id_needs_force(tmp_path, rx, capsys) -> None:
    frames = [("/can/tx", 10**9, SYNC, b"\x01\x00"), ("/can/tx", 10**9 + 10**6, SYNC, b"\x02\x00")]
    log = write_log(tmp_path / "e.mcap", frames, config=_config(), extended=frozenset({SYNC}))
    assert run(log, "--bus", f"virtual:{_chan(rx)}") == 2
    assert "extended" in capsys.readouterr().err
    assert rx.drain() == []


def test_force_sends_command(tmp_path, rx) -> None:
    frames = mixed_frames(16)
    log = write_log(tmp_path / "f.mcap", frames, config=_config())
    assert run(log, "--bus", f"virtual:{_chan(rx)}", "--ids", "COMMAND", "--force", "-q") == 0
    assert frames_of(rx.drain()) == [(i, d) for _, _, i, d in frames if i == COMMAND]


# ---- timing ------------------------------------------------------------------------------


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_gaps_are_the_logged_gaps_over_rate(tmp_path, rx, rate, capsys) -> None:
    frames = [f for f in mixed_frames(80) if f[2] != ENCODER]
    log = write_log(tmp_path / "g.mcap", frames, config=_config())
    argv = ["--bus", f"virtual:{_chan(rx)}", "--ids", "SYNC,COMMAND,DAEMON_HEARTBEAT", "--force"]
    assert run(log, *argv, "--rate", str(rate), "--json") == 0
    got = rx.drain()
    assert frames_of(got) == [(i, d) for _, _, i, d in frames]
    offset_s = (np.array([t for _, t, _, _ in frames]) - frames[0][1]) / 1e9 / rate
    lateness = np.array([m.timestamp for m in got]) - got[0].timestamp - offset_s
    half = len(lateness) // 2
    drift = np.median(lateness[half:]) - np.median(lateness[:half])
    assert abs(drift) < DRIFT_TOLERANCE_S, (drift, lateness)
    assert offset_s[-1] > 20 * DRIFT_TOLERANCE_S  # a span the tolerance cannot hide
    out = _json(capsys)
    t = out["timing_error_us"]
    gap_error = np.abs(np.diff(lateness))
    print(f"rate {rate}: gap error median {np.median(gap_error) * 1e6:.0f} us; sender's {t}")
    assert t["median"] <= t["p99"] <= t["max"] and out["late_frames"] <= len(got)


class FakeTime:
    """A clock that moves only when read (1 us), slept (by more than asked) or sent on."""

    def __init__(self, overshoot_ns: int, send_ns: int):
        self.now = 5_000_000_000
        self.overshoot_ns, self.send_ns = overshoot_ns, send_ns
        self.sleeps: list[tuple[int, float]] = []
        self.sent: list[tuple[int, can.Message]] = []

    def clock(self) -> int:
        self.now += 1_000
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append((self.now, s))
        self.now += round(s * 1e9) + self.overshoot_ns

    def send(self, msg: can.Message) -> bool:
        self.sent.append((self.now, msg))
        self.now += self.send_ns
        return True


@pytest.mark.parametrize("rate", [1.0, 2.5])
def test_the_schedule_is_absolute_no_drift(rate) -> None:
    """Each send is due at start + (t - t_first) / rate: sleeps that overshoot by 0.09 ms
    (within the shortest spin here, a quarter of 0.4 ms) and sends that cost 0.3 ms never add
    up. A relative schedule (sleep the gap after each
    send) would drift by 0.3 ms a frame, 0.6 s over these 2000 frames."""
    fake = FakeTime(overshoot_ns=90_000, send_ns=300_000)
    rng = np.random.default_rng(7)
    times = np.cumsum(rng.integers(1, 5, 2000) * 1_000_000) + 10**9
    msgs = [(int(t), can.Message(arbitration_id=SYNC, data=b"\x00\x00")) for t in times]
    plan = Plan(frames=len(msgs), first_ns=int(times[0]), last_ns=int(times[-1]))
    opts = PlayOptions("virtual", "x", rate=rate, loops=2)
    pacer = Pacer(fake.clock, fake.sleep)
    stats = play.play(fake.send, lambda: iter(msgs), plan, opts, pacer)
    sent = np.array([t for t, _ in fake.sent])
    span = int(times[-1] - times[0])
    offsets = np.concatenate([times - times[0], span + times - times[0]]) / rate
    error = sent - sent[0] - offsets
    # the second pass starts at the first's last frame: its first frame waits for that send
    boundary = len(msgs)
    assert abs(error[boundary]) <= fake.send_ns + 2_000
    assert np.abs(np.delete(error, boundary)).max() <= 2_000  # clock reads only: 1 us each
    assert stats.sent == 2 * len(msgs) and stats.late == 0
    assert stats.timing()["max"] <= 3 + fake.send_ns / 1e3  # us
    # every sleep ends at least the spin before the frame's time (the rest is spun): the
    # spin is 1 ms, or a quarter of the gap to the frame before when that is shorter
    gaps = np.diff(np.concatenate([[offsets[0] - 10**9], offsets]))
    index = np.searchsorted(sent, [at for at, _ in fake.sleeps], side="right")
    for (at, s), i in zip(fake.sleeps, index, strict=True):
        spin = min(SPIN_NS, gaps[i] / 4)
        assert at + s * 1e9 <= sent[i] - spin + 10
    assert len(fake.sleeps) >= len(msgs)  # it slept (a 0.4 ms gap minus a 0.3 ms send: no)


def test_late_frames_are_counted_and_do_not_delay_the_next() -> None:
    fake = FakeTime(overshoot_ns=0, send_ns=0)
    msgs = [(10**9 + k * 10_000_000, can.Message(arbitration_id=SYNC)) for k in range(10)]
    stall = {3: 25_000_000}  # the 4th send takes 25 ms (a preempted process)

    def send(msg):
        fake.send(msg)
        fake.now += stall.get(len(fake.sent) - 1, 0)
        return True

    plan = Plan(frames=10, first_ns=msgs[0][0], last_ns=msgs[-1][0])
    stats = play.play(
        send, lambda: iter(msgs), plan, PlayOptions("virtual", "x"), Pacer(fake.clock, fake.sleep)
    )
    sent = np.array([t for t, _ in fake.sent])
    due = sent[0] + np.arange(10) * 10_000_000
    late = (sent - due) > LATE_US * 1000
    assert late.tolist() == [False] * 4 + [True, True] + [False] * 4  # 15 ms, 5 ms late
    assert stats.late == 2
    assert abs(stats.max_error_ns - 15_000_000) < 10_000


def test_nearest_rank_is_numpys_inverted_cdf() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 100, 1001):
        values = rng.integers(0, 50, n)
        hist = Counter(values.tolist())
        for q in (0.5, 0.99, 1.0, 0.01):
            assert nearest_rank(hist, q) == np.percentile(values, q * 100, method="inverted_cdf")
    assert nearest_rank(Counter(), 0.5) is None


def test_ctrl_c_stops_cleanly_between_frames(tmp_path, rx, capsys) -> None:
    frames = mixed_frames(40)
    log = write_log(tmp_path / "c.mcap", frames, config=_config())
    timer = threading.Timer(0.6, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        code = run(log, "--bus", f"virtual:{_chan(rx)}", "--loop", "0", "--rate", "5", "--json")
    finally:
        timer.cancel()
    assert code == 128 + signal.SIGINT
    out = _json(capsys)
    assert out["stopped_by"] == "SIGINT"
    got = frames_of(rx.drain())
    once = [(i, d) for topic, _, i, d in frames if topic == "/can/tx" and i != COMMAND]
    assert len(got) == out["frames_sent"] > 0
    assert got == (once * (len(got) // len(once) + 1))[: len(got)]  # a whole prefix, in order


def test_frames_never_keep_their_recorded_channel(tmp_path) -> None:
    """SocketCAN's send goes to ``msg.channel`` on a socket bound to every interface: a
    replayed frame must not carry the log's ``can0``."""
    log = write_log(tmp_path / "ch.mcap", mixed_frames(8), config=_config())
    assert LogReader(log).records("/can/tx").__next__()["channel"] == "can0"
    sel = play.Selection(("/can/rx", "/can/tx"), None, COMMAND)
    got = [m for _, m in play.selected_frames(open_run(log), Window(), sel)]
    assert got and all(m.channel is None for m in got)


def test_the_spin_is_a_quarter_of_the_gap_at_most() -> None:
    assert play.spin_for(None, SPIN_NS) == SPIN_NS  # the first frame
    assert play.spin_for(10_000_000, SPIN_NS) == SPIN_NS
    assert play.spin_for(1_000_000, SPIN_NS) == 250_000  # 1 kHz: a quarter of a core at most
    assert play.spin_for(0, SPIN_NS) == 0  # frames of one cycle: back to back
    assert play.spin_for(1_000_000, 0) == 0  # --spin-us 0: sleep only
