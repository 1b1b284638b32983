"""hil/daemon/loop.py and hil/daemon/timing.py: the realtime cycle against the emulator's own serve loop.

The realtime tests run the loop on CLOCK_MONOTONIC at a 5 ms period against the real
emulator process loop (``plant_emulator.emulator.serve``) in a thread, both on python-can's
virtual bus. They check behaviour only (what was sent, counted, skipped); timing figures
come from bench/bench_loop.py.
"""

from __future__ import annotations

import threading
import time
import uuid

import can
import pytest

from drivers.bus import RigBus
from drivers.protocol import COMMAND, DAEMON_HEARTBEAT, DAEMON_RX, RIG_RX, SYNC, Protocol
from hil.config import RealtimeConfig, SetpointConfig, config_to_dict, load_config, parse_config
from hil.daemon.busload import bus_load, check_bus_load, frame_bits
from hil.daemon.loop import ControlLoop
from hil.daemon.setpoint import SetpointProfile
from hil.daemon.timing import (
    JitterStats,
    MonotonicClock,
    SimulatedClock,
    apply_realtime,
    sleep_until_ns,
    timer_slack_ns,
)
from hil.mcapio.sink import Sink
from hil.schema import ConfigError
from plant_emulator.emulator import Emulator, EmulatorSettings, serve
from plant_emulator.models import make_plant

STABLE = "configs/ma_hori_stable.yaml"


class Keep(Sink):
    """Keeps records in lists (a sink without a file, to inspect what the loop logged)."""

    def __init__(self):
        self.rec: dict[str, list] = {}

    def put(self, topic, record, log_time_ns=None):
        self.rec.setdefault(topic, []).append(dict(record))
        return True

    dropped = 0

    def close(self):
        return None


def _rt_cfg(**over):
    d = config_to_dict(load_config(STABLE))
    d["timing"].update(period_s=0.005, encoder_timeout_s=0.004, max_missed_cycles=1000)
    d["rig"].update(watchdog_s=5.0, sync_timeout_s=5.0)
    d.update(over)
    return parse_config(d)


class RecordingEmulator(Emulator):
    """The emulator, keeping every frame it received as ``(its clock's now, frame)``: what
    the daemon really sent, seen from the rig (not from the daemon's own log)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.received: list[tuple[float, can.Message]] = []

    def handle(self, msg, now=None):
        now = self.clock() if now is None else now
        self.received.append((now, msg))
        return super().handle(msg, now)


PROTO = Protocol()
_NAMES = {frame_id: name for name, frame_id in PROTO.ids.items()}
#: DAEMON_HEARTBEAT.state's value table in drivers/rig.dbc, raw value -> name
HB_STATES = {v: k for k, v in PROTO.choices(DAEMON_HEARTBEAT, "state").items()}


def decoded(received, name: str) -> list[tuple[float, dict]]:
    """``(rig time, raw values)`` of each ``name`` frame the rig received, in order."""
    codec = PROTO.codecs[name]
    return [(t, codec.decode(m.data)) for t, m in received if m.arbitration_id == codec.frame_id]


def assert_stopped_safely(emulator: RecordingEmulator, final_state: str = "stopped") -> None:
    """What the rig received at the end of a run: a mode-0 COMMAND for the last SYNC as the
    last COMMAND (taken: the drive is off), after a run that drove, then a last heartbeat."""
    names = [_NAMES.get(m.arbitration_id) for _, m in emulator.received]
    cmds = decoded(emulator.received, COMMAND)
    syncs = decoded(emulator.received, SYNC)
    assert any(v["enable"] == 1 for _, v in cmds), "the run never enabled the drive"
    last = cmds[-1][1]
    assert last["mode"] == PROTO.choices(COMMAND, "mode")["off"], last
    assert last["enable"] == 0 and last["fault_reset"] == 0 and last["value"] == 0.0, last
    last_cmd = len(names) - 1 - names[::-1].index(COMMAND)
    last_sync = len(names) - 1 - names[::-1].index(SYNC)
    assert last_sync < last_cmd and last["seq"] == syncs[-1][1]["seq"], (last, syncs[-1])
    # the rig took it: a COMMAND whose seq is not the last SYNC's is dropped (drive left on)
    assert emulator.decoder.malformed.get("unexpected_seq", 0) == 0
    assert not emulator.enabled
    hb = decoded(emulator.received, DAEMON_HEARTBEAT)
    assert names[-1] == DAEMON_HEARTBEAT and HB_STATES[hb[-1][1]["state"]] == final_state


def wait_for(
    condition, timeout_s: float = 30.0, what: str = "condition", poll_s: float = 0.001
) -> None:
    """Poll ``condition()`` until true; fail after ``timeout_s`` (an event wait, not a sleep)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(poll_s)


class EmulatorThread:
    """The emulator's real serve loop on its own virtual bus object, in a thread."""

    def __init__(self, cfg, channel: str):
        self.stop = threading.Event()
        self.bus = RigBus(
            can.Bus(interface="virtual", channel=channel), can_filters=Protocol().filters(RIG_RX)
        )
        self.emulator = RecordingEmulator(
            EmulatorSettings.from_config(cfg), make_plant(cfg.rig, cfg.encoder)
        )
        self.thread = threading.Thread(
            target=serve, args=(self.bus, self.emulator, self.stop.is_set), daemon=True
        )

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


def _run_realtime(cfg, should_stop=None):
    channel = f"test-loop-{uuid.uuid4().hex}"
    sink = Keep()
    with EmulatorThread(cfg, channel) as emu:
        daemon = RigBus(
            can.Bus(interface="virtual", channel=channel), can_filters=Protocol().filters(DAEMON_RX)
        )
        try:
            # the end of the run without the stop ramp: these tests count cycles to n_end
            # (the ramp is tests/test_supervisor_states.py's and tests/test_ctl_daemon.py's)
            loop = ControlLoop(
                cfg,
                daemon,
                MonotonicClock(),
                sink=sink,
                should_stop=should_stop,
                armed=True,
                ramp_at_end=False,
            )
            res = loop.run()
            sent = daemon.stats["tx"]
            # the emulator thread has handled every frame the loop sent (the stop COMMAND too)
            wait_for(lambda: len(emu.emulator.received) >= sent, what="the emulator's receive")
        finally:
            daemon.shutdown()
    return res, sink, emu.emulator


def test_realtime_loop_against_the_emulator_serve_loop():
    cfg = _rt_cfg(duration_s=0.4)
    res, sink, emu = _run_realtime(cfg)
    n_end = round(0.4 / 0.005)
    assert res.state == "finished", res.reason
    assert res.cycles + res.skipped_cycles == n_end
    assert res.last_seq <= n_end - 1
    # every cycle sent SYNC and COMMAND; the emulator took the valid ones
    assert emu.stats["syncs"] == res.cycles
    assert emu.stats["commands"] == res.cycles + 1  # + the mode-0 stop COMMAND
    assert not emu.enabled  # the stop COMMAND disabled the drive
    cyc = sink.rec["/hil/cycle"]
    assert all(c["t_wake_ns"] >= c["t_deadline_ns"] for c in cyc)
    assert all(c["t_command_ns"] >= c["t_sync_ns"] >= c["t_wake_ns"] for c in cyc)
    deadlines = [c["t_deadline_ns"] for c in cyc]
    # absolute deadlines: t0 + n T exactly, whatever the wake-up jitter
    assert all(
        d - deadlines[0] == c["seq"] * 5_000_000 for d, c in zip(deadlines, cyc, strict=True)
    )
    assert sink.rec["/hil/stats"][-1]["final"] is True
    assert max(c["speed_rad_s"] for c in cyc) > 10
    # on the rig's side: mode 0 last, then a final heartbeat `stopped`
    assert_stopped_safely(emu)
    # DAEMON_HEARTBEAT at the DBC's period over the run (wall clock: +-1), `enabled` while running
    hb = decoded(emu.received, DAEMON_HEARTBEAT)[:-1]
    period = PROTO.cycle_time_s(DAEMON_HEARTBEAT)
    assert abs(len(hb) - 0.4 / period) <= 1, len(hb)
    assert {HB_STATES[v["state"]] for _, v in hb[1:]} == {"enabled"}


def test_an_overrun_skips_deadlines_without_catch_up():
    """A 23 ms stall at a 5 ms period: the passed deadlines are skipped (seq gap), counted,
    and the plant (lockstep emulator) still advances by the seq delta."""
    cfg = _rt_cfg(duration_s=0.3)
    calls = {"n": 0}

    def stall():
        calls["n"] += 1
        if calls["n"] == 20:
            time.sleep(0.023)
        return False

    res, sink, emu = _run_realtime(cfg, stall)
    assert res.state == "finished", res.reason
    assert res.overruns >= 1 and res.skipped_cycles >= 3
    seqs = [c["seq"] for c in sink.rec["/hil/cycle"]]
    gaps = [b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False) if b - a > 1]
    n_end = round(0.3 / 0.005)
    assert sum(gaps) + (n_end - 1 - seqs[-1]) == res.skipped_cycles
    assert max(gaps) >= 3
    skipped_logged = sum(c["skipped_cycles"] for c in sink.rec["/hil/cycle"])
    assert skipped_logged == sum(gaps)
    assert emu._ticks == seqs[-1] - seqs[0]
    assert any("overrun" in m for _, m in res.events)


def test_lockstep_without_an_answer_faults_after_the_wall_clock_abort():
    """Lockstep over a bus where nobody answers: FAULT after timing.lockstep_abort_s."""
    d = config_to_dict(load_config(STABLE))
    d["timing"]["lockstep_abort_s"] = 0.2
    cfg = parse_config(d)
    channel = f"test-loop-{uuid.uuid4().hex}"
    listener = can.Bus(interface="virtual", channel=channel)
    bus = RigBus(can.Bus(interface="virtual", channel=channel))
    t0 = time.monotonic()
    res = ControlLoop(cfg, bus, SimulatedClock(), armed=True).run()
    waited = time.monotonic() - t0
    frames = []
    while (m := listener.recv(0)) is not None:
        frames.append(m)
    bus.shutdown()
    listener.shutdown()
    assert res.state == "fault" and "lockstep_abort_s" in res.reason
    assert waited >= 0.2
    cmd = [m for m in frames if m.arbitration_id == 0x131]
    assert len(cmd) == 1 and cmd[0].data[6] == 0  # mode 0 sent on the way out
    assert frames[0].arbitration_id == 0x110


def test_bus_load_matches_the_design_figures_and_refuses_above_the_limit():
    """docs/design.md, "Protocol": 3 frames per 1 ms cycle, 28.6-34.6 % of a 1 Mbit/s bus."""
    load = bus_load(Protocol(), 0.001, 1_000_000)
    assert 0.28 <= load.load < load.load_worst <= 0.35
    # 44 framing bits + 3 interframe bits + 8 per byte; stuffing <= 1 per 4 stuffed bits
    assert frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(0, worst_case_stuffing=True) == 47 + 8
    check_bus_load(load, 0.6)
    with pytest.raises(ConfigError, match="bus load"):
        check_bus_load(load, 0.3)
    slow = bus_load(Protocol(), 0.001, 125_000)
    assert slow.load_worst == pytest.approx(8 * load.load_worst, rel=1e-9)


def test_setpoint_profile_steps_ramp_and_offset():
    sp = SetpointProfile(SetpointConfig(steps=((0.0, 10.0), (0.5, 20.0)), offset_pct=4.1), 0.001)
    assert sp.step(0.0) == (10.0, pytest.approx(10.41))
    assert sp.step(0.499)[0] == 10.0
    assert sp.step(0.5)[0] == 20.0
    ramp = SetpointProfile(SetpointConfig(steps=((0.0, 1.0),), ramp_rate_per_s=100.0), 0.001)
    values = [ramp.step(n * 0.001)[0] for n in range(15)]
    assert values[:3] == pytest.approx([0.1, 0.2, 0.3])
    assert values[-1] == 1.0 and max(values) == 1.0


def test_sleep_until_never_wakes_early_and_returns_at_once_when_late():
    for spin in (0, 60_000):
        for _ in range(20):
            deadline = time.monotonic_ns() + 300_000
            woke = sleep_until_ns(deadline, spin)
            assert woke >= deadline and time.monotonic_ns() >= deadline
    past = time.monotonic_ns() - 1_000_000
    t0 = time.monotonic_ns()
    assert sleep_until_ns(past) >= past
    assert time.monotonic_ns() - t0 < 50_000_000


def test_simulated_clock_jumps_to_deadlines_and_never_back():
    c = SimulatedClock()
    assert c.sleep_until(5) == 5 and c.now_ns() == 5
    assert c.sleep_until(3) == 5
    assert c.now_s() == 5e-9


def test_apply_realtime_reports_failures_as_warnings():
    """A CPU that does not exist is a warning, not a crash; the GIL interval is applied."""
    import os
    import sys

    old_interval = sys.getswitchinterval()
    old_affinity = os.sched_getaffinity(0)
    old_slack = timer_slack_ns()
    try:
        rep = apply_realtime(
            RealtimeConfig(cpu_affinity=(4095,), gil_switch_interval_s=0.0002, timer_slack_ns=2000)
        )
        assert sys.getswitchinterval() == pytest.approx(0.0002)
        assert any("affinity" in w for w in rep.warnings)
        assert os.sched_getaffinity(0) == old_affinity
        if old_slack is not None:
            assert timer_slack_ns() == 2000
    finally:
        sys.setswitchinterval(old_interval)
        if old_slack is not None:
            apply_realtime(
                RealtimeConfig(gil_switch_interval_s=old_interval, timer_slack_ns=old_slack)
            )


def test_jitter_windows():
    j = JitterStats()
    for i in range(100):
        j.add(float(i), 2.0 * i)
    w = j.window()
    assert w["window_cycles"] == 100 and w["lateness_max_us"] == 99.0
    assert w["cycle_median_us"] == pytest.approx(99.0)
    j.add(1000.0, 1.0)
    w2 = j.window()
    assert w2["window_cycles"] == 1 and w2["lateness_median_us"] == 1000.0
    assert j.summary()["lateness_us"]["max"] == 1000.0
