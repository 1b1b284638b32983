"""The CiA 402 rig profile: hil/daemon/cia402_rig.py against plant_emulator/cia402_drive.py.

The drive's state machine is checked against canopen's CiA 402 tables (``State402``: an
implementation the drive does not use), the client's against the drive's own log, and the
whole profile end to end: `hil run` (the CLI, realtime at 5 ms as the hilrig host tests run)
against the emulated drive's serve loop in a thread, on python-can's virtual bus.
"""

from __future__ import annotations

import json
import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from canopen.profiles.p402 import State402

from drivers.bus import RigBus
from hil.cli import main
from hil.commands.run import _rig_profile
from hil.config import config_to_dict, load_config, parse_config
from hil.daemon.cia402_rig import Cia402Settings, controlword_for, drive_state
from hil.daemon.cycle import Command, CommandMode, State
from hil.daemon.inprocess_rig import run_sim
from hil.daemon.loop import ControlLoop
from hil.daemon.timing import MonotonicClock
from hil.metrics import step_metrics
from plant_emulator import cia402_drive as drv
from plant_emulator.cia402_drive import Cia402Drive, DriveSettings
from plant_emulator.emulator import serve
from plant_emulator.models import make_plant
from tests.test_loop import Keep, wait_for

SHIPPED = Path("configs/ma_hori_cia402.yaml")
#: canopen's state names -> the drive's
NAMES = {
    "NOT READY TO SWITCH ON": drv.NOT_READY,
    "SWITCH ON DISABLED": drv.SWITCH_ON_DISABLED,
    "READY TO SWITCH ON": drv.READY_TO_SWITCH_ON,
    "SWITCHED ON": drv.SWITCHED_ON,
    "OPERATION ENABLED": drv.OPERATION_ENABLED,
    "QUICK STOP ACTIVE": drv.QUICK_STOP_ACTIVE,
    "FAULT REACTION ACTIVE": drv.FAULT_REACTION_ACTIVE,
    "FAULT": drv.FAULT,
}
UP = [drv.SWITCH_ON_DISABLED, drv.READY_TO_SWITCH_ON, drv.SWITCHED_ON, drv.OPERATION_ENABLED]


def _cfg(**over) -> object:
    d = config_to_dict(load_config(SHIPPED))
    d["timing"].update(period_s=0.005, encoder_timeout_s=0.004, max_missed_cycles=1000)
    d["rig"].update(watchdog_s=5.0, sync_timeout_s=5.0)
    for key, value in over.items():
        section, _, name = key.partition("__")
        if name:
            d.setdefault(section, {})[name] = value
        else:
            d[section] = value
    return parse_config(d)


# ---- the drive's state machine against canopen's tables ----------------------------------


@pytest.mark.parametrize("state", list(NAMES.values()))
def test_each_statusword_decodes_to_its_state_in_canopens_table(state):
    assert NAMES[drive_state(drv.STATUSWORD_BITS[state] | drv.SW_REMOTE)] == state


@pytest.mark.parametrize(
    ("pair", "controlword"),
    [
        (pair, cw)
        for pair, cw in State402.TRANSITIONTABLE.items()
        if pair[0] not in ("START", "NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE")
    ],
    ids=lambda x: str(x),
)
def test_every_commanded_transition_of_canopens_table_is_the_drives(pair, controlword):
    """canopen's table (from the standard, independently of the drive's) says which
    controlword takes each state to which; the fault reset needs its edge (last cw 0)."""
    src, dst = (NAMES[s] for s in pair)
    code = 6 if dst == drv.OPERATION_ENABLED else 2  # 16 (quick stop -> enabled) needs 5-8
    assert drv.next_state(src, controlword, 0, code) == dst


def test_fault_reset_needs_a_rising_edge_and_quick_stop_ends_by_option_code():
    assert drv.next_state(drv.FAULT, 0x80, 0x80, 2) == drv.FAULT  # held high: no edge
    assert drv.next_state(drv.FAULT, 0x0F, 0x00, 2) == drv.FAULT  # enable is not a reset
    assert drv.next_state(drv.QUICK_STOP_ACTIVE, 0x0F, 0, 2) == drv.QUICK_STOP_ACTIVE
    assert drv.next_state(drv.SWITCH_ON_DISABLED, 0x0F, 0, 2) == drv.SWITCH_ON_DISABLED


def test_controlword_walks_up_only_when_enabled_and_quick_stops_on_a_daemon_fault():
    on = Command(1.0, CommandMode.TORQUE, True)
    walk, s = [], "SWITCH ON DISABLED"
    for _ in range(4):  # the client's walk driven through the drive's own table
        cw = controlword_for(on, s, State.RUNNING)
        walk.append(cw)
        s = next(k for k, v in NAMES.items() if v == drv.next_state(NAMES[s], cw, 0, 2))
    assert walk == [0x06, 0x07, 0x0F, 0x0F] and s == "OPERATION ENABLED"
    off = Command()
    assert controlword_for(off, "OPERATION ENABLED", State.STOPPED) == 0x06  # shutdown (8)
    assert controlword_for(off, "OPERATION ENABLED", State.FAULT) == 0x02  # quick stop (11)
    assert controlword_for(off, "QUICK STOP ACTIVE", State.FAULT) == 0x00  # disable (12)
    assert controlword_for(on, "FAULT", State.RUNNING) == 0x00  # never a reset by itself
    assert controlword_for(Command(fault_reset=True), "FAULT", State.ARMED) == 0x80


# ---- the profile end to end on the virtual bus -----------------------------------------


class Drive:
    """The emulated drive's real serve loop on its own virtual bus object, in a thread."""

    def __init__(self, cfg, channel: str, drive_cls=Cia402Drive):
        self.stop = threading.Event()
        self.bus = RigBus(can.Bus(interface="virtual", channel=channel))
        self.drive = drive_cls(DriveSettings.from_config(cfg), make_plant(cfg.rig, cfg.encoder))
        self.thread = threading.Thread(
            target=serve, args=(self.bus, self.drive, self.stop.is_set), daemon=True
        )

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


def _loop_run(cfg, drive_cls=Cia402Drive, during=None, clock=None):
    """The loop as `hil run` wires a cia402 config (its _Profile), armed at start;
    ``during(call, drive thread, loop)`` runs before each cycle and stops the run when true
    (a signal's stop: the ramp, then mode 0)."""
    channel = f"test-cia402-{uuid.uuid4().hex}"
    profile = _rig_profile(cfg)
    sink = Keep()
    with Drive(cfg, channel, drive_cls) as emu:
        bus = RigBus(can.Bus(interface="virtual", channel=channel), can_filters=profile.filters)
        try:
            calls = {"n": 0}

            def should_stop():  # `during` may act on the drive, and stop the run (True)
                calls["n"] += 1
                return bool(during is not None and during(calls["n"], emu, loop))

            loop = ControlLoop(
                cfg,
                bus,
                clock or MonotonicClock(),
                sink=sink,
                armed=True,
                rig_profile=profile.make,
                should_stop=should_stop,
            )
            profile.start(loop)
            res = loop.run()
            # the drive thread has handled every RPDO the loop sent (the stop's too)
            rpdos = sum(r["arbitration_id"] == 0x201 for r in sink.rec["/can/tx"])
            wait_for(lambda: emu.drive.stats["rpdos"] >= rpdos, what="the drive's receive")
        finally:
            bus.shutdown()
    return res, loop, emu.drive, sink


def _legal(log: list[str]) -> None:
    """Each step of a drive's state log is a transition of the standard (canopen's table,
    or an automatic one)."""
    back = {v: k for k, v in NAMES.items()}
    automatic = {
        (drv.FAULT_REACTION_ACTIVE, drv.FAULT),
        (drv.QUICK_STOP_ACTIVE, drv.SWITCH_ON_DISABLED),
        (drv.READY_TO_SWITCH_ON, drv.OPERATION_ENABLED),
    }
    for a, b in zip(log, log[1:], strict=False):
        ok = (back[a], back[b]) in State402.TRANSITIONTABLE or (a, b) in automatic
        ok = ok or b == drv.FAULT_REACTION_ACTIVE  # 13: from any state
        assert ok, f"{a} -> {b} is not a transition of CiA 402 ({log})"


def _running_fast(call, emu, loop) -> bool:
    """Stop once the drive runs the load above 20 rad/s (a loaded machine skips deadlines:
    a fixed duration may end before the walk)."""
    return loop.rig.drive == "OPERATION ENABLED" and loop.supervisor.last_step.speed_rad_s > 20


def test_the_walk_up_to_operation_enabled_and_down_on_stop():
    res, loop, drive, sink = _loop_run(_cfg(duration_s=20.0), during=_running_fast)
    assert res.state == "stopped", res.reason
    # the drive's own log: up 2, 3, 4; down on the stop's mode 0 by shutdown (8)
    assert drive.state_log == [*UP, drv.READY_TO_SWITCH_ON]
    _legal(drive.state_log)
    # the client saw the same walk in the statusword, one state per TPDO
    assert [NAMES[s] for _, s in loop.rig.drive_states] == UP
    # torque flowed only in operation enabled, and the loop closed on the drive's position
    cyc = sink.rec["/hil/cycle"]
    enabled_at = loop.rig.drive_states[-1][0]
    assert max(c["speed_rad_s"] for c in cyc) > 20
    assert all(c["speed_rad_s"] == 0.0 for c in cyc if c["seq"] <= enabled_at)


def test_a_drive_fault_walks_down_to_fault_and_faults_the_daemon():
    injected = []

    def fault_when_enabled(n, emu, loop):
        if loop.rig.drive == "OPERATION ENABLED" and not injected:
            injected.append(n)
            emu.drive._outbox.frames.extend(emu.drive.inject_fault())  # EMCY at the next frame

    res, loop, drive, _ = _loop_run(_cfg(duration_s=30.0), during=fault_when_enabled)
    assert res.state == "fault" and "EMCY 0x5000" in res.reason, res.reason
    assert drive.state_log == [*UP, drv.FAULT_REACTION_ACTIVE, drv.FAULT]
    _legal(drive.state_log)


def test_a_daemon_fault_quick_stops_the_drive():
    """A speed trip (the daemon's own FAULT) with the drive enabled: quick stop (11), then
    switch on disabled (12, automatic with option code 2)."""
    res, loop, drive, _ = _loop_run(_cfg(duration_s=30.0, limits__speed_trip_rad_s=20.0))
    assert res.state == "fault" and "speed" in res.reason, res.reason
    assert drive.state_log == [*UP, drv.QUICK_STOP_ACTIVE, drv.SWITCH_ON_DISABLED]
    _legal(drive.state_log)


class FaultedDrive(Cia402Drive):
    """A drive that boots with a latched fault (it needs the reset edge)."""

    def start(self, now=None):
        out = super().start(now)
        return out + self.inject_fault()


def test_a_latched_drive_fault_is_cleared_by_the_reset_edge_on_arming():
    res, loop, drive, _ = _loop_run(
        _cfg(duration_s=20.0), drive_cls=FaultedDrive, during=_running_fast
    )
    assert res.state == "stopped", res.reason
    assert drive.state_log == [
        drv.SWITCH_ON_DISABLED,
        drv.FAULT_REACTION_ACTIVE,
        drv.FAULT,
        *UP,
        drv.READY_TO_SWITCH_ON,
    ]
    _legal(drive.state_log)
    assert drive.stats["fault_0x5000"] == 1


class SilentDrive(Cia402Drive):
    """A drive whose heartbeat stops once it has been enabled (its PDOs go on)."""

    def _heartbeat_due(self, now):
        silent = self.stats["state_operation_enabled"] > 0
        return [] if silent else super()._heartbeat_due(now)


def test_drive_heartbeat_loss_faults_the_daemon():
    cfg = _cfg(duration_s=30.0, operation__rig_heartbeat_timeout_s=0.25)
    res, loop, drive, _ = _loop_run(cfg, drive_cls=SilentDrive)
    assert res.state == "fault" and "HEARTBEAT" in res.reason.upper(), res.reason
    assert drive.state_log[-2:] == [drv.QUICK_STOP_ACTIVE, drv.SWITCH_ON_DISABLED]


def _running_speeds(cycles) -> np.ndarray:
    return np.array([c["speed_rad_s"] for c in cycles if c["state"] == "running"])


def test_hil_run_cli_completes_a_step_experiment(tmp_path, monkeypatch, capsys):
    """`hil run CONFIG --lockstep --arm` (1 kHz: the controller's rate; lockstep, so the
    plant does not depend on this machine's load) with rig.profile cia402 against the drive:
    exit 0, and the step's metrics within a few per cent of the same config on the hilrig
    profile (`hil sim`: another protocol, its own emulator, the same plant). What differs:
    the per-mille torque quantum and the two cycles of the walk to operation enabled."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "run"))
    channel = f"test-cia402-{uuid.uuid4().hex}"
    d = config_to_dict(load_config(SHIPPED))
    d.update(duration_s=1.0, setpoint={"steps": [[0.0, 50.0]]})
    d["bus"]["channel"] = channel
    d["rig"].update(watchdog_s=5.0, sync_timeout_s=5.0)
    path = tmp_path / "cia402.yaml"
    path.write_text(yaml.safe_dump(d))
    cfg = parse_config(d)
    with Drive(cfg, channel) as emu:
        argv = ["run", str(path), "--lockstep", "--arm", "--json", "--log-dir", str(tmp_path)]
        code = main(argv)
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["state"] == "finished", out
    assert emu.drive.state_log == [*UP, drv.READY_TO_SWITCH_ON]
    from hil.mcapio.reader import LogReader

    got = _running_speeds(LogReader(out["log"]).records("/hil/cycle"))
    d["rig"]["profile"] = "hilrig"
    ref_sink = Keep()
    run_sim(parse_config(d), ref_sink)
    ref = _running_speeds(ref_sink.rec["/hil/cycle"])
    t = cfg.timing.period_s
    m = step_metrics(np.arange(len(got)) * t, got, 50.0)
    r = step_metrics(np.arange(len(ref)) * t, ref, 50.0)
    assert abs(m.final - 50.0) < 0.5, m
    assert m.rise_time_s == pytest.approx(r.rise_time_s, rel=0.1), (m, r)
    assert abs(m.overshoot_pct - r.overshoot_pct) < 3.0, (m, r)
    assert m.settling_time_s["5%"] == pytest.approx(r.settling_time_s["5%"], rel=0.15), (m, r)


def test_a_missing_drive_is_a_start_up_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    d = config_to_dict(_cfg(cia402__sdo_timeout_s=0.05))
    d["bus"]["channel"] = f"test-cia402-{uuid.uuid4().hex}"
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(d))
    code = main(["run", str(path), "--arm", "--json", "--log-dir", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["state"] == "error"
    assert "SDO read 0x6076:0" in out["reason"], out["reason"]


@pytest.mark.parametrize(
    ("eds", "said"),
    [("missing.eds", "not a readable EDS"), ("short.eds", "lacks objects the cia402 profile uses")],
)
def test_a_bad_eds_is_a_config_error_before_any_bus(tmp_path, capsys, eds, said):
    text = drv.EDS_PATH.read_text()
    (tmp_path / "short.eds").write_text(text.replace("[6076]", "[6099]"))
    d = config_to_dict(load_config(SHIPPED))
    d["cia402"]["eds"] = str(tmp_path / eds)
    d["bus"]["channel"] = f"test-cia402-{uuid.uuid4().hex}"
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(d))
    assert main(["run", str(path), "--arm", "--log-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cia402.eds = " in err and said in err, err
    assert not list(tmp_path.glob("*.mcap"))  # nothing opened, nothing logged


# ---- config --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value", "named"),
    [
        ("limits__command_mode", "voltage", "limits.command_mode"),
        ("cia402__node_id", 128, "cia402.node_id"),
        ("cia402__node_id", 0, "cia402.node_id"),
        ("cia402__quick_stop_option_code", 9, "cia402.quick_stop_option_code"),
        ("operation__rig_heartbeat_timeout_s", 0.1, "operation.rig_heartbeat_timeout_s"),
        ("encoder__counter_bits", 16, "encoder.counter_bits"),
    ],
)
def test_config_errors_name_the_key(tmp_path, capsys, key, value, named):
    d = config_to_dict(load_config(SHIPPED))
    section, _, name = key.partition("__")
    d[section][name] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    assert main(["config", "check", str(path)]) == 2
    assert f"{named} = " in capsys.readouterr().err


def test_the_settings_follow_the_config():
    s = Cia402Settings.from_config(_cfg(cia402__polarity="reversed", cia402__node_id=5))
    assert s.polarity == 0xC0 and s.node_id == 5
    assert [f["can_id"] for f in s.filters()] == [0x185, 0x85, 0x705, 0x585]
    assert Path(s.eds_path).name == "cia402.eds" and Path(s.eds_path).is_file()
