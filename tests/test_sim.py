"""`hil sim`: the daemon loop and the emulator in one process, lockstep, against independent checks.

Each test runs the real chain (controller, protocol codecs, python-can virtual bus, emulator,
plant, MCAP writer process) and checks it against something it did not compute itself: a
second run, scipy's continuous closed loop, the config's limits, the frames on the bus.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal as sps

from drivers.protocol import COMMAND, DAEMON_HEARTBEAT, ENCODER, SYNC
from hil.cli import main
from hil.config import config_to_dict, load_config, parse_config
from hil.control.approx import crone1
from hil.daemon.inprocess_rig import run_sim
from hil.mcapio import LogReader, is_complete, schema_for, validate
from tests.child_signals import default_stop_signals
from tests.test_loop import HB_STATES, PROTO, RecordingEmulator, decoded, wait_for

ROOT = Path(__file__).resolve().parent.parent
STABLE = ROOT / "configs" / "ma_hori_stable.yaml"
DULF = ROOT / "configs" / "dulf_dc_motor.yaml"
#: control-relevant fields of /hil/cycle (docs/design.md, "Determinism")
CONTROL_FIELDS = (
    "seq",
    "count",
    "count_unwrapped",
    "rig_time_us",
    "encoder_status",
    "speed_rad_s",
    "setpoint_rad_s",
    "command_raw",
    "command_applied",
    "command_mode",
    "saturated",
    "integrator_state",
    "encoder_missing",
    "flags",
    "state",
)


def _cfg(path: Path, **over):
    d = config_to_dict(load_config(path))
    for key, value in over.items():
        node = d
        *parents, leaf = key.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return parse_config(d, str(path))


def _write_cfg(tmp_path: Path, path: Path, name: str, **over) -> Path:
    import yaml

    out = tmp_path / name
    out.write_text(yaml.safe_dump(config_to_dict(_cfg(path, **over))))
    return out


def _sim_json(capsys, *argv: str) -> dict:
    capsys.readouterr()
    assert main(["sim", *argv, "--json", "-q"]) == 0
    return json.loads(capsys.readouterr().out)


def test_two_runs_equal_bit_for_bit(tmp_path, capsys):
    runs = []
    for i in range(2):
        s = _sim_json(capsys, str(STABLE), "--duration", "0.4", "--log-dir", str(tmp_path / str(i)))
        assert s["state"] == "finished" and s["log_complete"] and s["log_dropped"] == 0
        by = LogReader(s["log"]).by_topic()
        runs.append(by)
    a, b = runs
    for topic in ("/hil/cycle", "/plant/state"):
        assert len(a[topic]) == len(b[topic]) == 400
    for ra, rb in zip(a["/hil/cycle"], b["/hil/cycle"], strict=True):
        assert {k: ra[k] for k in CONTROL_FIELDS} == {k: rb[k] for k in CONTROL_FIELDS}
    # every plant-state field is control-relevant (time_s too: plant time in lockstep)
    for ra, rb in zip(a["/plant/state"], b["/plant/state"], strict=True):
        assert ra == rb
    # the runs did something: the speed left zero and the command moved
    speeds = [r["speed_rad_s"] for r in a["/hil/cycle"]]
    assert max(speeds) > 40
    # every topic the log promises is there, each record valid against its schema
    for topic in ("/hil/cycle", "/can/rx", "/can/tx", "/hil/config", "/hil/events", "/hil/stats"):
        assert a[topic], topic
        for rec in (a[topic][0], a[topic][-1]):
            assert validate(rec, schema_for(topic)) == [], topic
    # a cycle's COMMAND on the bus carries the cycle's command (f32) and seq
    tx = [r for r in a["/can/tx"] if r["arbitration_id"] == 0x131]
    assert len(tx) >= 400
    cyc = a["/hil/cycle"][123]
    frame = next(r for r in tx if int.from_bytes(bytes(r["data"][4:6]), "little") == 123)
    value = np.frombuffer(bytes(frame["data"][:4]), "<f4")[0]
    assert value == np.float32(cyc["command_applied"])


def test_dc_motor_fopi_matches_the_continuous_closed_loop():
    """Dulf's FO-PI on 194/(0.06025 s + 1) against scipy's continuous closed loop.

    The reference is C(s) P(s) / (1 + C(s) P(s)) with C = Kp + Ki G(s)/s, G the exact CRONE
    approximant of s^(1-alpha) the config names (built here from hil.control.approx.crone1,
    the rational function, not its discretisation). The sim differs by its discretisation:
    Tustin for G, backward Euler for 1/s, the zero-order hold of the command and one period
    of delay (synchronous cycle mode): together about 1.5 T of delay, so the speed error is
    bounded by 1.5 T max|dy/dt|. After the transient (t >= 1 s, |dy/dt| small) what is left is
    the encoder quantisation seen through Kp: allow 0.02 rad/s (2e-4 of the setpoint).
    """
    cfg = load_config(DULF)
    c, m, T = cfg.controller, cfg.rig.model, cfg.timing.period_s
    run = run_sim(cfg, duration_s=2.0)
    assert run.result.state == "finished" and run.result.saturated_cycles == 0
    y = np.asarray(run.true_speed)
    t = np.arange(y.size) * T
    g = crone1(1.0 - c.alpha, *c.band_rad_s, c.approx_order)
    ng, dg = g.tf()
    num_c = np.polyadd(c.kp * np.polymul(dg, [1.0, 0.0]), c.ki * ng)
    den_c = np.polymul(dg, [1.0, 0.0])
    num_l = np.polymul(num_c, [m.gain])
    den_l = np.polymul(den_c, [m.tau_s, 1.0])
    ref = cfg.setpoint.steps[0][1]
    _, y_ref = sps.step(sps.TransferFunction(num_l, np.polyadd(den_l, num_l)), T=t)
    y_ref = ref * y_ref
    dydt = np.abs(np.gradient(y_ref, T))
    err = np.abs(y - y_ref)
    assert err.max() <= 1.5 * T * dydt.max()
    assert err[t >= 1.0].max() < 0.02
    # and the loop really tracks: at 100 rad/s within 0.3 % after 2 s, overshoot-free
    assert abs(y[-1] - ref) < 0.003 * ref
    assert y.max() < ref * 1.01


def test_dc_motor_reaches_the_setpoint_with_zero_steady_state_error(capsys):
    """The shipped Dulf config (split form: a true integrator) ends at 100 rad/s."""
    s = _sim_json(capsys, str(DULF), "--no-log")
    (step,) = s["steps_true_speed"]
    assert step["setpoint"] == 100.0
    assert abs(step["steady_state_error"]) < 0.05  # 0.05 %; the s^0.05 tail still creeps
    assert s["saturation_share"] == 0.0


def test_stable_config_is_stable_and_the_paper_config_chatters(capsys):
    """ma_hori_stable: settles, no cycle at the torque limit after the rise; paper gains:
    the command sits at the limit most of the time (docs/papers.md: Kp = 18 > 2J/T)."""
    cfg = load_config(STABLE)
    runs = run_sim(cfg, duration_s=1.0)
    res = runs.result
    sat = np.frombuffer(res.saturated, np.int8)
    assert sat[500:].sum() == 0
    true = np.asarray(runs.true_speed)
    target = cfg.setpoint.steps[0][1]
    assert np.abs(true[500:] - target).max() < 0.05 * target
    paper = _cfg(ROOT / "configs" / "ma_hori_paper.yaml", bus__interface="virtual")
    p = run_sim(paper, duration_s=0.5).result
    assert p.saturation_share > 0.5
    assert res.saturation_share < 0.2


def _drop_encoders(seqs):
    def tamper(msg):
        if msg.arbitration_id == 0x121 and msg.data[6] in seqs:
            return None
        return msg

    return tamper


def test_missing_encoder_repeats_marks_and_faults_after_the_limit(tmp_path):
    """Lost ENCODERs: measurement repeated, cycle marked, COMMAND still sent; more than
    timing.max_missed_cycles in a row: mode 0 and FAULT."""
    from hil.mcapio import open_sink

    limit = 5
    cfg = _cfg(STABLE, timing__max_missed_cycles=limit)
    lost = set(range(100, 104))
    first_dead = 200
    dead = set(range(first_dead, 256))

    def tamper(msg):  # seq low byte; the run is shorter than 256 cycles
        if msg.arbitration_id == 0x121 and (msg.data[6] in lost or msg.data[6] in dead):
            return None
        return msg

    sink = open_sink(tmp_path, cfg.logging, run_name="missing")
    run = run_sim(cfg, sink, duration_s=0.25, tamper=tamper)
    sink.close()
    res = run.result
    assert res.state == "fault"
    # the fault comes on the (limit+1)-th missing cycle in a row
    assert res.last_seq == first_dead + limit
    by = LogReader(sink.path).by_topic()
    cyc = {r["seq"]: r for r in by["/hil/cycle"]}
    for n in lost:
        assert cyc[n]["encoder_missing"] and cyc[n]["speed_rad_s"] == cyc[99]["speed_rad_s"]
        assert cyc[n]["count"] == cyc[99]["count"]
        assert cyc[n]["command_mode"] == 1  # still commanding
    assert not cyc[104]["encoder_missing"] and cyc[104]["missed_in_a_row"] == 0
    assert [cyc[first_dead + i]["missed_in_a_row"] for i in range(limit + 1)] == list(
        range(1, limit + 2)
    )
    assert cyc[first_dead + limit]["command_mode"] == 0
    assert cyc[first_dead + limit]["state"] == "fault"
    cmds = [r for r in by["/can/tx"] if r["arbitration_id"] == 0x131]
    seqs = [int.from_bytes(bytes(r["data"][4:6]), "little") for r in cmds]
    for n in range(first_dead + limit + 1):  # one COMMAND per cycle, missing or not
        assert n in seqs
    assert cmds[-1]["data"][6] == 0  # mode 0 last
    assert res.encoder_missing == len(lost) + limit + 1


def test_malformed_frames_are_counted_and_dropped():
    """A wrong-DLC ENCODER is counted as malformed and the cycle treated as missing."""
    import can

    def tamper(msg):
        if msg.arbitration_id == 0x121 and msg.data[6] in (50, 51):
            return can.Message(arbitration_id=0x121, is_extended_id=False, data=msg.data[:7])
        return msg

    res = run_sim(load_config(STABLE), duration_s=0.1, tamper=tamper).result
    assert res.state == "finished"
    assert res.malformed == {"wrong_dlc": 2}
    assert res.encoder_missing == 2


def _latched_rig():
    """An in-process rig whose command watchdog has tripped (a latched fault) before any
    loop starts: one SYNC and a valid COMMAND arm the watchdog, then silence past
    rig.watchdog_s. Returns (cfg, clock, proto, rig)."""
    from drivers.protocol import Protocol
    from hil.daemon.inprocess_rig import InProcessRig
    from hil.daemon.timing import SimulatedClock

    cfg = load_config(STABLE)
    clock = SimulatedClock()
    proto = Protocol()
    rig = InProcessRig(cfg, clock, protocol=proto)
    # one SYNC + valid COMMAND arm the watchdog; then silence past rig.watchdog_s
    rig.send(proto.message("SYNC", {"seq": 7}))
    rig.send(
        proto.message(
            "COMMAND",
            {"value": 0.0, "seq": 7, "mode": 1, "enable": 1, "fault_reset": 0, "saturated": 0},
        )
    )
    clock.sleep_until(round((cfg.rig.watchdog_s + 0.01) * 1e9))
    rig.send(proto.message("SYNC", {"seq": 8}))
    assert rig.emulator.fault
    return cfg, clock, proto, rig


def test_a_latched_rig_fault_is_cleared_by_the_reset_edge_before_enabling():
    """The emulator trips its watchdog (latched fault) before the loop starts; the loop
    sends fault_reset 0 then 1, sees the fault clear, then enables and runs."""
    from hil.daemon.loop import ControlLoop

    cfg, clock, proto, rig = _latched_rig()
    while rig.recv(0) is not None:
        pass
    clock2_start = clock.now_ns()
    loop = ControlLoop(
        cfg,
        rig,
        clock,
        duration_s=0.2,
        protocol=proto,
        answers_synchronously=True,
        armed=True,
        ramp_at_end=False,
    )
    res = loop.run()
    rig.shutdown()
    assert clock.now_ns() > clock2_start
    assert res.state == "finished", res.reason
    assert rig.emulator.stats["fault_resets"] == 1
    assert not rig.emulator.fault
    states = [m for _, m in res.events if m.startswith("state")]
    assert states[:3] == [
        "state init -> ready: rig answers and its HEARTBEAT is heard",
        "state ready -> armed: armed by start; rig fault latched: fault-reset edges",
        "state armed -> running: rig fault cleared",
    ]
    # ready waits for the rig's next HEARTBEAT (0.1 s), then one reset edge: 2 cycles
    since = loop.supervisor.running_since
    assert since is not None and since <= round(cfg.rig.heartbeat_period_s / 1e-3) + 3
    assert res.running_cycles == res.cycles - since


def test_a_latched_rig_fault_is_not_reset_without_arming():
    """Starting is not arming: the latched fault stays, the drive stays off, state ready."""
    from hil.daemon.cycle import State
    from hil.daemon.loop import ControlLoop

    cfg, clock, proto, rig = _latched_rig()
    loop = ControlLoop(cfg, rig, clock, duration_s=0.2, protocol=proto, answers_synchronously=True)
    res = loop.run()
    rig.shutdown()
    assert rig.emulator.stats["fault_resets"] == 0 and rig.emulator.fault
    assert res.running_cycles == 0
    assert loop.supervisor.state in (State.READY, State.STOPPED)


def _cycles_logged(folder: Path) -> bool:
    """True once an (unfinished) log in ``folder`` holds a /hil/cycle record."""
    for path in folder.glob("*.mcap"):
        try:
            return next(LogReader(path).records("/hil/cycle"), None) is not None
        except Exception:  # a file still being started
            return False
    return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_with_mode_0_last_and_a_readable_log(tmp_path, sig):
    """SIGINT or SIGTERM to a real `hil sim` process: exit 0, a complete MCAP whose /can/tx
    ends with a mode-0 COMMAND for the last SYNC and a last heartbeat `stopped`."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil",
            "sim",
            str(STABLE),
            "--duration",
            "120",
            "--json",
            "--log-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=ROOT,
        preexec_fn=default_stop_signals,  # the test relies on SIGINT's default in the child
    )
    try:
        # until the writer has flushed a chunk with loop cycles in it
        wait_for(lambda: _cycles_logged(tmp_path), 60, "logged cycles", poll_s=0.05)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    s = json.loads(out)
    assert s["state"] == "stopped" and 0 < s["cycles"] < 120_000
    (path,) = tmp_path.glob("*.mcap")
    assert is_complete(path)
    by = LogReader(path).by_topic()
    frames = [(r["arbitration_id"], bytes(r["data"])) for r in by["/can/tx"]]
    cmds = [PROTO.codecs[COMMAND].decode(d) for i, d in frames if i == PROTO.ids[COMMAND]]
    syncs = [PROTO.codecs[SYNC].decode(d) for i, d in frames if i == PROTO.ids[SYNC]]
    torque = PROTO.choices(COMMAND, "mode")["torque_nm"]
    assert cmds[-1]["mode"] == 0 and cmds[-1]["enable"] == 0 and cmds[-2]["mode"] == torque
    assert cmds[-1]["seq"] == syncs[-1]["seq"]
    last_id, last_data = frames[-1]
    assert last_id == PROTO.ids[DAEMON_HEARTBEAT]
    assert HB_STATES[PROTO.codecs[DAEMON_HEARTBEAT].decode(last_data)["state"]] == "stopped"
    assert len(by["/hil/cycle"]) == s["cycles"]


def test_bus_load_above_the_limit_is_refused(tmp_path, capsys):
    cfg = _write_cfg(tmp_path, STABLE, "fast.yaml", timing__period_s=0.0002)
    capsys.readouterr()
    assert main(["sim", str(cfg), "--log-dir", str(tmp_path / "logs")]) == 2
    err = capsys.readouterr().err
    assert "bus.max_bus_load" in err and "bus load" in err
    assert not (tmp_path / "logs").exists()  # refused before the log (and any bus)


def test_config_errors_exit_2_before_any_bus_or_log(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(STABLE.read_text().replace("kp: 0.5", "kpp: 0.5"))
    logs = tmp_path / "logs"
    for cmd in ("sim", "run"):
        capsys.readouterr()
        assert main([cmd, str(bad), "--log-dir", str(logs)]) == 2
        assert "kpp" in capsys.readouterr().err
    mismatch = _write_cfg(tmp_path, STABLE, "volt.yaml", limits__command_mode="voltage")
    assert main(["sim", str(mismatch), "--log-dir", str(logs)]) == 2
    assert "limits.command_mode" in capsys.readouterr().err
    assert main(["sim", str(STABLE), "--duration", "-1", "--log-dir", str(logs)]) == 2
    assert not logs.exists()


@pytest.mark.parametrize("field", ["count", "speed_rad_s"])
def test_speed_and_count_follow_the_plant(field):
    """The loop's measurement is the plant's, through the encoder: count = floor(angle/step)."""
    cfg = load_config(STABLE)
    from hil.mcapio.sink import Sink

    class Keep(Sink):  # a list, to read the records without a file
        def __init__(self):
            self.rec = {"/hil/cycle": [], "/plant/state": []}

        def put(self, topic, record, log_time_ns=None):
            if topic in self.rec:
                self.rec[topic].append(dict(record))
            return True

        dropped = 0

    k = Keep()
    run_sim(cfg, k, duration_s=0.2)
    step = 2 * np.pi / cfg.encoder.counts_per_rev
    for c, p in zip(k.rec["/hil/cycle"], k.rec["/plant/state"], strict=True):
        assert c["seq"] == p["seq"]
        if field == "count":
            assert c["count"] == int(np.floor(p["motor_angle_rad"] / step))
    sp = np.array([c["speed_rad_s"] for c in k.rec["/hil/cycle"]])
    ang = np.array([p["motor_angle_rad"] for p in k.rec["/plant/state"]])
    # count-difference speed: within one count per period of the true mean speed
    mean_true = np.diff(ang) / cfg.timing.period_s
    assert np.abs(sp[1:] - mean_true).max() <= step / cfg.timing.period_s + 1e-9


def test_a_rig_fault_while_running_is_a_fault_with_mode_0():
    """ENCODER(150) reports a tripped watchdog and a latched fault: FAULT at that cycle,
    its COMMAND is mode 0, and nothing follows."""
    import can

    def tamper(msg):
        if msg.arbitration_id == 0x121 and msg.data[6] == 150:
            data = bytearray(msg.data)
            data[7] |= 0b110  # bits 57 (watchdog_tripped) and 58 (fault)
            return can.Message(arbitration_id=0x121, is_extended_id=False, data=bytes(data))
        return msg

    from hil.mcapio.sink import Sink

    class Commands(Sink):
        def __init__(self):
            self.modes = []

        def put(self, topic, record, log_time_ns=None):
            if topic == "/can/tx" and record["arbitration_id"] == 0x131:
                self.modes.append(
                    (int.from_bytes(bytes(record["data"][4:6]), "little"), record["data"][6])
                )
            return True

        dropped = 0

    k = Commands()
    res = run_sim(load_config(STABLE), k, duration_s=0.3, tamper=tamper).result
    assert res.state == "fault" and "watchdog_tripped" in res.reason
    assert res.last_seq == 150
    assert k.modes[-1] == (150, 0) and k.modes[-2] == (149, 1)


def test_daemon_heartbeats_reach_the_rig_at_the_dbc_period(monkeypatch):
    """DAEMON_HEARTBEAT every Protocol().cycle_time_s(DAEMON_HEARTBEAT) of (simulated) time,
    as the rig received them: boot_up while the loop is starting (the first ENCODERs are
    lost), enabled once running, and a last one `stopped` (`fault` after a FAULT:
    tests/test_stop_paths.py). States by DAEMON_HEARTBEAT.state's value table in the DBC."""
    from hil.daemon import inprocess_rig

    emulators = []

    class Emu(RecordingEmulator):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            emulators.append(self)

    monkeypatch.setattr(inprocess_rig, "Emulator", Emu)
    lost = 250  # ENCODERs lost at the start: cycles 0..249 have no measurement
    encoders = {"n": 0}

    def tamper(msg):
        if msg.arbitration_id == PROTO.ids[ENCODER]:
            encoders["n"] += 1
            if encoders["n"] <= lost:
                return None
        return msg

    duration = 2.0
    cfg = _cfg(STABLE, timing__max_missed_cycles=1000)
    T = cfg.timing.period_s
    res = run_sim(cfg, duration_s=duration, tamper=tamper).result
    assert res.state == "finished" and res.encoder_missing == lost
    (emu,) = emulators
    hb = decoded(emu.received, DAEMON_HEARTBEAT)
    assert emu.stats["daemon_heartbeats"] == len(hb)
    *periodic, (_, final) = hb
    period = PROTO.cycle_time_s(DAEMON_HEARTBEAT)
    assert abs(len(periodic) - duration / period) <= 1, len(periodic)
    times = np.array([t for t, _ in periodic])
    assert times[0] < T and np.abs(np.diff(times) - period).max() < T / 2
    for t, v in periodic:
        want = "boot_up" if t < lost * T else "enabled"
        assert HB_STATES[v["state"]] == want, (t, v)
    assert {HB_STATES[v["state"]] for _, v in periodic} == {"boot_up", "enabled"}
    assert HB_STATES[final["state"]] == "stopped"
    assert emu.received[-1][1].arbitration_id == PROTO.ids[DAEMON_HEARTBEAT]


def test_a_served_run_that_ends_in_fault_reports_fault():
    """With a control socket (a desk) a FAULT does not end the run: the daemon waits for
    `hil ctl reset`. A run that reaches its end still in FAULT reports state `fault` (status
    1), not `finished`; the same run without the fault finishes."""
    import contextlib

    import can

    def tamper(msg):
        if msg.arbitration_id == 0x121 and msg.data[6] == 150:
            data = bytearray(msg.data)
            data[7] |= 0b110  # watchdog_tripped and fault
            return can.Message(arbitration_id=0x121, is_extended_id=False, data=bytes(data))
        return msg

    def serve(loop):
        return contextlib.nullcontext()

    cfg = load_config(STABLE)
    res = run_sim(cfg, duration_s=0.3, tamper=tamper, serve=serve).result
    assert res.state == "fault" and "watchdog_tripped" in res.reason, res.reason
    assert res.last_seq > 150  # served: the run went on after the FAULT
    assert run_sim(cfg, duration_s=0.3, serve=serve).result.state == "finished"
