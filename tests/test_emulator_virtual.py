"""The emulator on python-can's virtual bus in one process, against the plant driven directly.

A scripted master sends SYNC and COMMAND over the bus to the emulator's real serve loop (in a
thread) and checks each ENCODER against a second plant advanced by hand with the schedule
the cycle mode defines.
"""

from __future__ import annotations

import struct
import threading
import uuid
from dataclasses import replace

import can
import pytest

from drivers.bus import RigBus
from drivers.protocol import DAEMON_RX, RIG_RX, FrameDecoder, Protocol
from hil.config import load_config
from plant_emulator.emulator import Emulator, EmulatorSettings, serve
from plant_emulator.models import make_plant

CFG = load_config("configs/ma_hori_stable.yaml")
PROTO = Protocol()
T = CFG.timing.period_s


def _inputs(n: int) -> list[float]:
    """Commands crossing zero and the drive limit (3.84 Nm), as f32 (COMMAND.value's type)."""
    return [_f32((-1) ** (k // 7) * (0.5 + 0.9 * (k % 7))) for k in range(n)]


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


class Master:
    """The test's bus master on a virtual channel."""

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.dec = FrameDecoder(PROTO, DAEMON_RX)

    def expect(self, name: str, timeout: float = 5.0) -> dict:
        end = timeout
        while True:
            msg = self.bus.recv(end)
            assert msg is not None, f"no {name} within {timeout} s"
            got = self.dec.decode(msg)
            if got is not None and got[0] == name:
                return got[1]

    def sync(self, seq: int) -> dict:
        self.bus.send(PROTO.message("SYNC", {"seq": seq}))
        return self.expect("ENCODER")

    def command(self, seq: int, value: float, *, enable: int = 1, reset: int = 0) -> None:
        self.bus.send(
            PROTO.message(
                "COMMAND",
                {
                    "value": value,
                    "seq": seq,
                    "mode": 1,
                    "enable": enable,
                    "fault_reset": reset,
                    "saturated": 0,
                },
            )
        )


class Served:
    """An Emulator behind its real serve loop on a virtual channel, in a thread."""

    def __init__(self, settings: EmulatorSettings, on_state=None):
        self.channel = f"emu-{uuid.uuid4().hex}"
        self.emulator = Emulator(settings, make_plant(CFG.rig, CFG.encoder), on_state=on_state)
        self.bus = RigBus(
            can.Bus(interface="virtual", channel=self.channel),
            can_filters=PROTO.filters(RIG_RX),
        )
        self.stop = threading.Event()
        self.thread = threading.Thread(
            target=serve, args=(self.bus, self.emulator, self.stop.is_set), daemon=True
        )

    def __enter__(self) -> Served:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


def _settings(mode: str, **kw) -> EmulatorSettings:
    base = EmulatorSettings.from_config(CFG)
    d = T if mode == "synchronous" else CFG.command_delay_s
    # generous watchdogs: this test is about the plant, not the wall clock
    return replace(
        base, cycle_mode=mode, command_delay_s=d, watchdog_s=30.0, sync_timeout_s=30.0, **kw
    )


def _run_master(served: Served, seqs: list[int], inputs: list[float]) -> list[dict]:
    master = Master(served.channel)
    try:
        master.expect("HEARTBEAT")  # boot-up
        answers = []
        for seq, u in zip(seqs, inputs, strict=True):
            answers.append(master.sync(seq))
            master.command(seq, u)
        return answers
    finally:
        master.bus.shutdown()


@pytest.mark.parametrize("mode", ["immediate", "synchronous"])
def test_encoder_answers_match_the_plant_driven_directly(mode: str) -> None:
    settings = _settings(mode)
    n = 120
    start = 65530  # wraps after 6 cycles
    seqs = [(start + k) % 65536 for k in range(n)]
    inputs = _inputs(n)
    with Served(settings) as served:
        answers = _run_master(served, seqs, inputs)

    ref = make_plant(CFG.rig, CFG.encoder)
    d = settings.command_delay_s
    u_prev = 0.0
    for k, (seq, ans) in enumerate(zip(seqs, answers, strict=True)):
        if k > 0:  # plant time t_k = k T; the old input until t_(k-1) + d, then the new one
            t0, t1 = (k - 1) * T, k * T
            if d < T:
                ref.advance((t0 + d) - t0, u_prev)
                ref.advance(t1 - (t0 + d), inputs[k - 1])
            else:
                ref.advance(t1 - t0, u_prev)
            u_prev = inputs[k - 1]
        assert ans["seq"] == seq & 0xFF
        assert ans["count"] == ref.encoder_count(), f"cycle {k}"
        assert ans["rig_time_us"] == round(k * T * 1e6) % 65536
        assert ans["drive_saturated"] == int(ref.drive_saturated)
        assert ans["enabled"] == (1 if k > 0 else 0)
        assert ans["fault"] == 0 and ans["watchdog_tripped"] == 0 and ans["sync_lost"] == 0
    assert any(a["drive_saturated"] for a in answers)  # 4.1 and 4.5 Nm were clamped
    assert served.emulator.decoder.malformed_total == 0


def test_seq_gap_advances_plant_time_by_the_gap() -> None:
    with Served(_settings("immediate")) as served:
        master = Master(served.channel)
        master.expect("HEARTBEAT")
        a = master.sync(65534)
        b = master.sync(1)  # 65535 and 0 skipped: three periods
        c = master.sync(1)  # repeated: answered again, no time passes
        master.bus.shutdown()
    assert (b["rig_time_us"] - a["rig_time_us"]) % 65536 == round(3 * T * 1e6)
    assert c["rig_time_us"] == b["rig_time_us"] and c["count"] == b["count"]
    assert served.emulator.decoder.malformed["repeated_seq"] == 1


def test_two_lockstep_runs_are_equal_bit_for_bit() -> None:
    def once() -> tuple[list[dict], list[dict]]:
        states: list[dict] = []
        with Served(_settings("immediate"), on_state=states.append) as served:
            answers = _run_master(served, list(range(300)), _inputs(300))
        return answers, states

    a1, s1 = once()
    a2, s2 = once()
    assert a1 == a2
    assert len(s1) == 300 and s1 == s2
    assert [s["seq"] for s in s1] == list(range(300))
    assert len({s["motor_speed_rad_s"] for s in s1}) > 100  # the plant really moved
