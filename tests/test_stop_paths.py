"""Every way a run ends sends a mode-0 COMMAND for the last SYNC as the last COMMAND.

hil/daemon/loop.py promises it for ANY stop: the end of the duration, SIGINT/SIGTERM,
a FAULT, an exception (a sink or a tamper hook that raises mid-run), a lost bus. Each case
is checked on what the rig *received* (an emulator that keeps every frame handed to it), not
on the daemon's log: the last COMMAND decodes to mode 0 / enable 0, carries the last SYNC's
seq (the rig drops a COMMAND of another seq and would keep the drive on), the drive is off,
and a last DAEMON_HEARTBEAT (``stopped``, or ``fault`` after a FAULT) follows.

``hil sim``: :func:`~hil.daemon.inprocess_rig.run_sim` (lockstep, in process).
``hil run``: :class:`~hil.daemon.loop.ControlLoop` on CLOCK_MONOTONIC over a RigBus on
python-can's virtual bus against the emulator's serve loop in a thread (tests/test_loop.py),
wrapped as `hil run` wraps it (SIGINT/SIGTERM through the commands' Stopper, a lost bus an
``error`` result). The real `hil sim` process under SIGINT/SIGTERM: tests/test_sim.py.
"""

from __future__ import annotations

import math
import signal
import uuid
from typing import NamedTuple

import can
import pytest

from drivers.bus import BusLost, RigBus
from drivers.protocol import COMMAND, DAEMON_RX, ENCODER, SYNC
from hil.commands.common import Stopper
from hil.config import load_config
from hil.daemon import inprocess_rig
from hil.daemon.inprocess_rig import run_sim
from hil.daemon.loop import ControlLoop
from hil.daemon.result import LoopResult
from hil.daemon.timing import MonotonicClock
from hil.mcapio.sink import Sink
from hil.mcapio.topics import CAN_TX, CYCLE, PLANT_STATE
from tests.test_loop import (
    PROTO,
    EmulatorThread,
    RecordingEmulator,
    _rt_cfg,
    assert_stopped_safely,
    decoded,
    wait_for,
)

STABLE = "configs/ma_hori_stable.yaml"
AT = 150  #: the cycle (seq) in which a run is ended
SYNC_ID, ENCODER_ID, COMMAND_ID = (PROTO.ids[n] for n in (SYNC, ENCODER, COMMAND))


class Boom(RuntimeError):
    """The exception the tests inject."""


class RaisingSink(Sink):
    """Accepts records until ``when(topic, record)`` is true, then raises :class:`Boom`."""

    def __init__(self, when=lambda topic, record: False):
        self.when = when

    def put(self, topic, record, log_time_ns=None):
        if self.when(topic, record):
            raise Boom(f"sink failed on {topic}")
        return True

    dropped = 0

    def close(self):
        return None


def _nth(n: int, topic: str, frame_id: int | None = None):
    """``when`` for :class:`RaisingSink`: true on the ``n``-th record of ``topic`` (of that
    frame id): with skipped deadlines (`hil run` on a loaded machine) seq and count differ."""
    seen = {"n": 0}

    def when(t, record) -> bool:
        if t != topic or (frame_id is not None and record["arbitration_id"] != frame_id):
            return False
        seen["n"] += 1
        return seen["n"] == n

    return when


class _Calls:
    """``should_stop``: False, then ``then()`` from call ``AT + 1`` (the check before cycle AT)."""

    def __init__(self, then):
        self.n = 0
        self.then = then

    def __call__(self) -> bool:
        self.n += 1
        return self.then() if self.n > AT else False


def _raise(exc):
    def hook():
        raise exc

    return hook


def _with_fault_bits(msg):
    """``msg`` (an ENCODER) reporting a tripped watchdog and a latched fault."""
    data = bytearray(msg.data)
    data[7] |= 0b110
    return can.Message(arbitration_id=ENCODER_ID, is_extended_id=False, data=bytes(data))


def _fault_bits_at(msg):
    """ENCODER(AT) reports a tripped watchdog and a latched fault (a rig fault while running)."""
    if msg.arbitration_id == ENCODER_ID and msg.data[6] == AT:
        return _with_fault_bits(msg)
    return msg


class _RaiseOnEncoder:
    """A tamper hook that raises on the rig's ENCODER of cycle AT (inside the SYNC's send)."""

    def __init__(self):
        self.encoders = 0

    def __call__(self, msg):
        if msg.arbitration_id == ENCODER_ID:
            self.encoders += 1
            if self.encoders == AT + 1:
                raise Boom("tamper failed")
        return msg


class _LosingRig(inprocess_rig.InProcessRig):
    """The in-process rig whose recv raises BusLost once SYNC(AT) has gone out."""

    def __init__(self, *args, **kw):
        self.syncs = 0
        super().__init__(*args, **kw)

    def send(self, msg, timeout=None):
        self.syncs += msg.arbitration_id == SYNC_ID
        return super().send(msg, timeout)

    def recv(self, timeout):
        if self.syncs > AT:
            raise BusLost("interface_down", "test: the bus went away in recv")
        return super().recv(timeout)


#: name -> (run_sim keyword arguments (made fresh per run), the result state, or the
#: exception it raises). Each ends the run in cycle AT, or (should_stop: checked before a
#: cycle begins) before it.
SIM_STOPS = {
    "end_of_duration": ({}, "finished"),
    "should_stop": ({"should_stop": lambda: _Calls(lambda: True)}, "stopped"),
    "keyboard_interrupt": ({"should_stop": lambda: _Calls(_raise(KeyboardInterrupt))}, "stopped"),
    "fault": ({"tamper": lambda: _fault_bits_at}, "fault"),
    "sink_raises_on_cycle": ({"sink": lambda: RaisingSink(_nth(AT + 1, CYCLE))}, Boom),
    "sink_raises_on_sync_frame": (
        {"sink": lambda: RaisingSink(_nth(AT + 1, CAN_TX, SYNC_ID))},
        Boom,
    ),
    "sink_raises_on_plant_state": (
        {"sink": lambda: RaisingSink(_nth(AT + 1, PLANT_STATE))},
        Boom,
    ),
    "tamper_raises": ({"tamper": _RaiseOnEncoder}, Boom),
    "bus_lost_in_recv": ({}, BusLost),
}


@pytest.mark.parametrize("case", list(SIM_STOPS))
def test_hil_sim_sends_mode_0_last_on_every_stop_path(case, monkeypatch):
    makers, outcome = SIM_STOPS[case]
    kwargs = {key: make() for key, make in makers.items()}
    emulators: list[RecordingEmulator] = []

    class Emu(RecordingEmulator):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            emulators.append(self)

    monkeypatch.setattr(inprocess_rig, "Emulator", Emu)
    if case == "bus_lost_in_recv":
        monkeypatch.setattr(inprocess_rig, "InProcessRig", _LosingRig)
    cfg = load_config(STABLE)
    duration = 0.3 if outcome == "finished" else 1.0
    if isinstance(outcome, str):
        res = run_sim(cfg, duration_s=duration, **kwargs).result
        assert res.state == outcome, res.reason
    else:
        with pytest.raises(outcome):
            run_sim(cfg, duration_s=duration, **kwargs)
    (emu,) = emulators
    last_sync = decoded(emu.received, SYNC)[-1][1]["seq"]
    if outcome == "finished":
        assert last_sync == round(duration / cfg.timing.period_s) - 1
    elif case == "should_stop":  # a signal stops through the setpoint ramp, then mode 0
        sp = cfg.setpoint.steps[0][1]
        ramp = math.ceil(sp / (cfg.operation.stop_ramp_rad_s2 * cfg.timing.period_s))
        hold = round(cfg.operation.stop_hold_s / cfg.timing.period_s)
        assert last_sync == AT - 1 + ramp + hold
    else:
        assert last_sync == (AT - 1 if case == "keyboard_interrupt" else AT)
    assert_stopped_safely(emu, "fault" if outcome == "fault" else "stopped")


# ---- hil run: the realtime loop over a RigBus ---------------------------------------------


class LosingBus:
    """A RigBus wrapper that loses the bus from cycle AT on (``where``: recv or send).

    Counts the frames that reached the bus and keeps every frame the loop tried to send.
    """

    def __init__(self, bus: RigBus, where: str | None):
        self.bus = bus
        self.where = where
        self.syncs = 0
        self.sent = 0
        self.attempts: list[can.Message] = []
        self.stats = bus.stats

    def send(self, msg, timeout=None):
        self.attempts.append(msg)
        if msg.arbitration_id == SYNC_ID:
            self.syncs += 1
        if self.where == "send" and self.syncs > AT:
            raise BusLost("interface_down", "test: the interface went down in send")
        ok = self.bus.send(msg, timeout)
        self.sent += 1
        return ok

    def recv(self, timeout):
        if self.where == "recv" and self.syncs > AT:
            raise BusLost("interface_down", "test: the interface went down in recv")
        return self.bus.recv(timeout)


class Run(NamedTuple):
    result: LoopResult
    emulator: RecordingEmulator
    bus: LosingBus
    error: BaseException | None  #: what loop.run() raised (other than BusLost)


def _hil_run(cfg, *, where=None, sink=None, should_stop=None, bus_cls=LosingBus) -> Run:
    """The loop as `hil run` drives it: the Stopper's flag as should_stop, BusLost an
    ``error`` result (hil/commands/run.py's _run_loop); waits until the emulator thread has
    handled every frame that reached the bus."""
    channel = f"test-stop-{uuid.uuid4().hex}"
    error = None
    with EmulatorThread(cfg, channel) as emu:
        raw = RigBus(
            can.Bus(interface="virtual", channel=channel), can_filters=PROTO.filters(DAEMON_RX)
        )
        bus = bus_cls(raw, where)
        try:
            with Stopper() as stop:
                loop = ControlLoop(
                    cfg,
                    bus,
                    MonotonicClock(),
                    sink=sink,
                    should_stop=should_stop(stop) if should_stop else stop,
                    armed=True,
                )
                try:
                    loop.run()
                except BusLost as exc:
                    loop.result.state, loop.result.reason = "error", str(exc)
                except Exception as exc:
                    error = exc
            wait_for(lambda: len(emu.emulator.received) >= bus.sent, what="the emulator's receive")
        finally:
            raw.shutdown()
    return Run(loop.result, emu.emulator, bus, error)


def _signal_at(sig):
    """should_stop: the Stopper's flag, with ``sig`` raised at this process before cycle AT."""

    def make(stop):
        calls = {"n": 0}

        def should_stop():
            calls["n"] += 1
            if calls["n"] == AT + 1:
                signal.raise_signal(sig)
            return stop()

        return should_stop

    return make


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_hil_run_sends_mode_0_last_on_a_signal(sig):
    run = _hil_run(_rt_cfg(duration_s=30.0), should_stop=_signal_at(sig))
    assert run.result.state == "stopped" and run.result.reason == "signal"
    # stopped at the signal (a few cycles on at most: the handler runs between bytecodes)
    assert AT <= run.result.cycles < AT + 50
    assert_stopped_safely(run.emulator)


def test_hil_run_sends_mode_0_last_at_the_end_and_on_keyboard_interrupt():
    run = _hil_run(_rt_cfg(duration_s=0.3))
    assert run.result.state == "finished"
    assert_stopped_safely(run.emulator)
    run = _hil_run(
        _rt_cfg(duration_s=30.0), should_stop=lambda stop: _Calls(_raise(KeyboardInterrupt))
    )
    assert run.result.state == "stopped" and run.result.reason == "KeyboardInterrupt"
    assert run.result.cycles == AT
    assert_stopped_safely(run.emulator)


class _FaultBus(LosingBus):
    """The first ENCODER after the AT-th SYNC arrives with the fault bits set (a rig fault
    while running). Not "the ENCODER of seq AT": a loaded machine may skip that deadline,
    and seq AT never goes out."""

    faulted_seq: int | None = None  #: the seq byte of the ENCODER that carried them

    def recv(self, timeout):
        msg = self.bus.recv(timeout)
        if msg is None or msg.arbitration_id != ENCODER_ID or self.faulted_seq is not None:
            return msg
        if self.syncs <= AT:
            return msg
        self.faulted_seq = msg.data[6]
        return _with_fault_bits(msg)


def test_hil_run_sends_mode_0_last_on_a_fault():
    run = _hil_run(_rt_cfg(duration_s=30.0), bus_cls=_FaultBus)
    assert run.result.state == "fault" and "watchdog_tripped" in run.result.reason
    assert run.bus.faulted_seq is not None
    # the loop stopped in that ENCODER's cycle (the frame carries the seq's low byte)
    assert run.result.last_seq & 0xFF == run.bus.faulted_seq
    assert_stopped_safely(run.emulator, "fault")


@pytest.mark.parametrize("where", ["cycle_record", "sync_frame"])
def test_hil_run_sends_mode_0_last_when_the_sink_raises(where):
    when = _nth(AT + 1, CYCLE) if where == "cycle_record" else _nth(AT + 1, CAN_TX, SYNC_ID)
    run = _hil_run(_rt_cfg(duration_s=30.0), sink=RaisingSink(when))
    assert isinstance(run.error, Boom)
    assert run.result.state == "error" and "Boom" in run.result.reason
    assert len(decoded(run.emulator.received, SYNC)) == AT + 1
    assert_stopped_safely(run.emulator)


def test_hil_run_sends_mode_0_last_when_recv_loses_the_bus():
    """BusLost from recv after AT cycles: the bus still sends, the stop COMMAND reaches the rig."""
    run = _hil_run(_rt_cfg(duration_s=30.0), where="recv")
    assert run.result.state == "error" and "went down in recv" in run.result.reason
    assert len(decoded(run.emulator.received, SYNC)) == AT + 1
    assert_stopped_safely(run.emulator)


def test_hil_run_tries_mode_0_last_when_send_loses_the_bus():
    """BusLost from send (interface down from SYNC(AT) on): nothing more reaches the rig, but
    the last COMMAND the loop tried is mode 0 for the last SYNC that went out, and the failure
    to send it is an event (the rig's own watchdog disables the drive then)."""
    run = _hil_run(_rt_cfg(duration_s=30.0), where="send")
    res = run.result
    assert res.state == "error" and "went down in send" in res.reason
    assert any("stop command not sent" in m for _, m in res.events)
    codec = PROTO.codecs[COMMAND]
    tried = [codec.decode(m.data) for m in run.bus.attempts if m.arbitration_id == COMMAND_ID]
    assert any(c["enable"] == 1 for c in tried)
    assert tried[-1]["mode"] == 0 and tried[-1]["enable"] == 0
    # the rig saw AT cycles (SYNC and COMMAND each) and nothing after the interface went down
    syncs = decoded(run.emulator.received, SYNC)
    assert len(syncs) == AT and len(decoded(run.emulator.received, COMMAND)) == AT
    assert run.emulator.received[-1][1].arbitration_id == COMMAND_ID
