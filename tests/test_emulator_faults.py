"""Watchdogs, the latched fault and its reset edge, heartbeat, malformed frames, realtime clock.

The emulator is driven through ``handle``/``poll`` with explicit monotonic times (the same
API ``hil sim`` uses), so the watchdog thresholds are checked exactly, without sleeping.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from pathlib import Path

import can
import pytest

from drivers.protocol import DAEMON_RX, FrameDecoder, Protocol
from hil.config import load_config
from plant_emulator.emulator import Emulator, EmulatorSettings
from plant_emulator.models import make_plant

CFG = load_config("configs/ma_hori_stable.yaml")
PROTO = Protocol()
DEC = FrameDecoder(PROTO, DAEMON_RX)
CODES = PROTO.choices("EMCY", "code")
STATES = PROTO.choices("HEARTBEAT", "state")
WD = CFG.rig.watchdog_s
SYNC_TO = CFG.rig.sync_timeout_s


def _emulator(**kw) -> Emulator:
    settings = replace(EmulatorSettings.from_config(CFG), **kw)
    em = Emulator(settings, make_plant(CFG.rig, CFG.encoder), boot_counter=7, clock=lambda: 0.0)
    return em


def _decode(frames: list[can.Message]) -> list[tuple[str, dict]]:
    return [DEC.decode(m) for m in frames]


def _names(frames) -> list[str]:
    return [n for n, _ in _decode(frames)]


def _sync(em: Emulator, seq: int, now: float) -> tuple[dict, list]:
    out = _decode(em.handle(PROTO.message("SYNC", {"seq": seq}), now))
    enc = [v for n, v in out if n == "ENCODER"]
    assert len(enc) == 1
    return enc[0], [(n, v) for n, v in out if n != "ENCODER"]


def _cmd(em: Emulator, seq: int, now: float, value=1.0, *, enable=1, reset=0, mode=1) -> list:
    msg = PROTO.message(
        "COMMAND",
        {
            "value": value,
            "seq": seq,
            "mode": mode,
            "enable": enable,
            "fault_reset": reset,
            "saturated": 0,
        },
    )
    return _decode(em.handle(msg, now))


def _run(em: Emulator, seqs, t0: float, dt: float = 0.001, **cmd) -> tuple[float, dict]:
    t = t0
    enc = {}
    for s in seqs:
        enc, _ = _sync(em, s, t)
        _cmd(em, s, t, **cmd)
        t += dt
    return t, enc


def test_boot_heartbeat_then_states_and_boot_counter() -> None:
    em = _emulator()
    first = _decode(em.start(0.0))
    assert first == [("HEARTBEAT", {"state": STATES["boot_up"], "boot_counter": 7})]
    assert em.poll(0.05) == []  # not due before heartbeat_period_s
    hb = _decode(em.poll(em.settings.heartbeat_period_s))
    assert hb == [("HEARTBEAT", {"state": STATES["ready"], "boot_counter": 7})]
    enc, _ = _sync(em, 0, 0.15)
    assert enc["booted"] == 1
    _cmd(em, 0, 0.15)
    _sync(em, 1, 0.19)
    _cmd(em, 1, 0.19)
    hb = _decode(em.poll(0.2))
    assert hb[0][1]["state"] == STATES["enabled"]
    em.handle(PROTO.message("DAEMON_HEARTBEAT", {"state": 1, "boot_counter": 3}), 0.2)
    enc, _ = _sync(em, 2, 0.201)
    assert enc["booted"] == 0 and enc["enabled"] == 1


@pytest.mark.parametrize("which", ["command", "sync"])
def test_watchdog_trips_latches_and_needs_the_reset_edge(which: str) -> None:
    # both watchdogs default to 50 ms; the SYNC case shortens its own so it trips first
    em = _emulator() if which == "command" else _emulator(sync_timeout_s=SYNC_TO / 2)
    sync_to = em.settings.sync_timeout_s
    em.start(0.0)
    t, enc = _run(em, range(10), 0.0, value=2.0)
    assert enc["enabled"] == 1
    if which == "command":  # SYNCs go on, COMMANDs stop
        t_last_cmd = t - 0.001
        enc, other = _sync(em, 10, t_last_cmd + WD * 0.99)
        assert enc["fault"] == 0 and other == []
        enc, other = _sync(em, 11, t_last_cmd + WD * 1.01)
        code, bit = CODES["command_timeout"], "watchdog_tripped"
    else:  # everything stops; the watchdog is polled
        t_last_sync = t - 0.001
        assert em.poll(t_last_sync + sync_to * 0.99) == []
        other = _decode(em.poll(t_last_sync + sync_to * 1.01))
        enc, _ = _sync(em, 10, t_last_sync + sync_to * 1.02)
        code, bit = CODES["sync_timeout"], "sync_lost"
    assert ("EMCY", {"code": code}) in other
    assert enc["fault"] == 1 and enc[bit] == 1 and enc["enabled"] == 0
    assert em.plant.state()["command"] == 0.0  # input to zero at the trip
    t = em._last_sync_mono + 0.001
    seq = em._last_seq + 1
    # a restarted daemon just sending enabled commands (even with reset high) stays at zero
    for _ in range(5):
        enc, _ = _sync(em, seq, t)
        assert _cmd(em, seq, t, value=2.0, reset=1) == []
        seq, t = seq + 1, t + 0.001
    enc, _ = _sync(em, seq, t)
    assert enc["fault"] == 1 and em.plant.applied_input == 0.0
    assert em.plant.state()["command"] == 0.0
    # the edge: reset low, then high
    assert _cmd(em, seq, t, value=2.0, reset=0) == []
    seq, t = seq + 1, t + 0.001
    _sync(em, seq, t)
    out = _cmd(em, seq, t, value=2.0, reset=1)
    assert out == [("EMCY", {"code": CODES["no_error"]})]
    seq, t = seq + 1, t + 0.001
    enc, _ = _sync(em, seq, t)
    assert enc["fault"] == 0 and enc[bit] == 0 and enc["enabled"] == 1
    assert em.plant.state()["command"] == pytest.approx(2.0)
    assert (
        em.stats[f"trip_{code and ('command_timeout' if which == 'command' else 'sync_timeout')}"]
        == 1
    )


def test_watchdogs_are_not_armed_before_the_master_speaks() -> None:
    em = _emulator()
    em.start(0.0)
    assert _names(em.poll(10.0)) == ["HEARTBEAT"]
    assert not em.fault


def test_command_beyond_the_drive_limit_is_clamped() -> None:
    em = _emulator()
    em.start(0.0)
    _run(em, range(3), 0.0, value=50.0)
    enc, _ = _sync(em, 3, 0.003)
    assert enc["drive_saturated"] == 1
    assert em.plant.applied_input == pytest.approx(CFG.rig.drive.limit)


def _raw_command(value: float, seq: int, mode: int = 1) -> can.Message:
    data = struct.pack("<fHBB", value, seq, mode, 1)
    return can.Message(arbitration_id=PROTO.ids["COMMAND"], is_extended_id=False, data=data)


def test_malformed_commands_are_counted_dropped_and_do_not_feed_the_watchdog() -> None:
    em = _emulator()
    em.start(0.0)
    _run(em, range(3), 0.0, value=1.0)
    _sync(em, 3, 0.003)
    bad = [
        _raw_command(math.nan, 3),
        _raw_command(math.inf, 3),
        _raw_command(5.0, 3, mode=9),
        _raw_command(5.0, 3, mode=2),  # voltage to a torque rig
        _raw_command(5.0, 2),  # answers an old SYNC
        can.Message(arbitration_id=PROTO.ids["COMMAND"], is_extended_id=False, data=b"\x00\x01"),
        can.Message(arbitration_id=PROTO.ids["SYNC"], is_extended_id=False, data=b"\x00\x01\x02"),
    ]
    for m in bad:
        assert em.handle(m, 0.0031) == []
    assert dict(em.decoder.malformed) == {
        "non_finite": 2,
        "unknown_mode": 1,
        "wrong_mode": 1,
        "unexpected_seq": 1,
        "wrong_dlc": 2,
    }
    enc, _ = _sync(em, 4, 0.004)
    assert em.plant.state()["command"] == pytest.approx(1.0)  # still the last valid command
    out = _decode(em.poll(0.002 + WD * 1.01))  # last valid COMMAND at t = 0.002
    assert ("EMCY", {"code": CODES["command_timeout"]}) in out


def test_realtime_clock_immediate_and_synchronous() -> None:
    for mode in ("immediate", "synchronous"):
        em = _emulator(plant_clock="realtime", cycle_mode=mode)
        ref = make_plant(CFG.rig, CFG.encoder)
        states: list[dict] = []
        em.on_state = states.append
        em.start(10.0)
        enc, _ = _sync(em, 0, 10.0)
        assert enc["rig_time_us"] == 0
        _cmd(em, 0, 10.0002, value=3.0)  # arrives 0.2 ms after SYNC(0)
        enc, _ = _sync(em, 1, 10.0013)  # SYNC(1) 1.3 ms after start
        assert enc["rig_time_us"] == round(0.0013 * 1e6)
        if mode == "immediate":  # on arrival
            ref.advance(10.0002 - 10.0, 0.0)
            ref.advance(10.0013 - 10.0 - (10.0002 - 10.0), 3.0)
        else:  # at SYNC(1), so not yet seen in ENCODER(1)
            ref.advance(10.0013 - 10.0, 0.0)
        assert enc["count"] == ref.encoder_count()
        assert em.plant.state()["motor_speed_rad_s"] == ref.motor_speed_rad_s
        assert states[-1]["input"] == 3.0  # held from now on, in both modes
        assert states[-1]["plant_time_s"] == pytest.approx(0.0013)


# ---- forged SYNC seq jumps ------------------------------------------------------------

SEQ_HALF = 1 << 15  # SYNC.seq is 16 bits; a jump of half the range or more counts as backwards


def test_a_forged_sync_seq_jump_catches_up_at_most_the_bound_then_re_anchors() -> None:
    em = _emulator()
    period = em.settings.period_s
    bound = CFG.rig.max_sync_catch_up_s
    assert em.settings.max_sync_catch_up_s == bound == pytest.approx(0.1)
    em.start(0.0)
    _run(em, range(3), 0.0, value=1.0)
    t_before = em._t
    forged = 2 + SEQ_HALF - 1  # the longest forward jump: 32.8 s of plant time at 1 ms
    enc, other = _sync(em, forged, 0.003)
    assert other == []  # no fitting EMCY code: counted only
    assert em._t - t_before == pytest.approx(bound, abs=period / 2)  # not 32.8 s
    assert enc["rig_time_us"] == round(em._t * 1e6) % 65536
    assert em.counters()["sync_catch_up_clamped"] == 1
    # the forged seq is the new reference: a COMMAND for it is accepted, the next SYNC is +1
    assert _cmd(em, forged, 0.0031) == []
    assert em.stats["commands"] == 4
    t_anchor = em._t
    _sync(em, (forged + 1) % 65536, 0.004)
    assert em._t - t_anchor == pytest.approx(period)
    assert em.counters()["sync_catch_up_clamped"] == 1
    assert "unexpected_seq" not in em.decoder.malformed


def test_a_jump_within_the_bound_is_followed_exactly() -> None:
    em = _emulator()
    em.start(0.0)
    _run(em, range(3), 0.0)
    n = round(em.settings.max_sync_catch_up_s / em.settings.period_s)  # 100 periods
    _sync(em, 2 + n, 0.003)  # e.g. a daemon overrun that skipped n - 1 cycles
    assert em._t == pytest.approx((2 + n) * em.settings.period_s)
    assert "sync_catch_up_clamped" not in em.counters()


def test_a_flood_of_forged_syncs_costs_little_cpu_per_frame() -> None:
    import time

    em = _emulator()
    em.start(0.0)
    _run(em, range(3), 0.0, value=1.0)
    seq, now, cpu = 2, 0.003, []
    for _ in range(20):
        seq = (seq + SEQ_HALF - 1) % 65536
        msg = PROTO.message("SYNC", {"seq": seq})
        c0 = time.process_time()
        em.handle(msg, now)
        cpu.append(time.process_time() - c0)
        now += 0.0001
    per_frame = sum(cpu) / len(cpu)
    # 100 periods of the three-inertia plant: ~1 ms; unbounded (32767 periods) it was ~0.19 s
    assert per_frame < 0.02, f"{per_frame * 1e3:.1f} ms CPU per forged SYNC"
    assert em.counters()["sync_catch_up_clamped"] == 20
    assert em._t == pytest.approx(0.002 + 20 * em.settings.max_sync_catch_up_s)


def test_the_catch_up_bound_is_configurable_and_bounded(tmp_path) -> None:
    from hil.schema import ConfigError

    text = Path("configs/ma_hori_stable.yaml").read_text()
    for bad in ("0.0", "-1.0", "100.0", ".nan"):
        path = tmp_path / "c.yaml"
        path.write_text(text.replace("rig:\n", f"rig:\n  max_sync_catch_up_s: {bad}\n", 1))
        with pytest.raises(ConfigError, match="max_sync_catch_up_s"):
            load_config(path)
    path.write_text(text.replace("rig:\n", "rig:\n  max_sync_catch_up_s: 0.01\n", 1))
    em = Emulator(EmulatorSettings.from_config(load_config(path)), make_plant(CFG.rig, CFG.encoder))
    em.start(0.0)
    _sync(em, 0, 0.0)
    _sync(em, 1000, 0.001)
    assert em._t == pytest.approx(0.01) and em.counters()["sync_catch_up_clamped"] == 1
    # below one period: one period per SYNC still (a lockstep step is never cut)
    em = _emulator(max_sync_catch_up_s=0.0001)
    em.start(0.0)
    _sync(em, 0, 0.0)
    _sync(em, 5, 0.001)
    assert em._t == pytest.approx(em.settings.period_s)
