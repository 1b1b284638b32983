"""`hil replay --check`: the logged controller re-run on the logged cycles, bit for bit.

Logs are made by the daemon's own code (``hil sim``, or ``run_sim`` with a lockstep loop
that skips deadlines and an operator desk that changes the config, stops and re-arms at
fixed cycles), so the check is held against what the supervisor really did. A copy of a log
with one command altered by 1e-3, a cycle record dropped or a config revision dropped
(rewritten with the ``mcap`` library's writer) must fail, naming the first bad seq.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.writer import Writer

from hil.cli import main
from hil.config import config_to_dict, load_config, parse_config
from hil.daemon import inprocess_rig
from hil.daemon.changes import apply_set
from hil.daemon.controller_builder import build_law, build_limits
from hil.daemon.loop import ControlLoop
from hil.daemon.operator import OperatorDesk
from hil.mcapio import LogReader, config_record, open_sink, schemas
from hil.mcapio.topics import CONFIG, CYCLE
from hil.replay.check import same_bits

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def hil(capsys, *argv: str) -> tuple[int, str, str]:
    """``hil ARGV`` in this process: (status, stdout, stderr)."""
    capsys.readouterr()
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def sim_log(capsys, tmp_path: Path, config: Path, *extra: str) -> tuple[Path, dict]:
    """A fresh ``hil sim --json`` log and its summary."""
    rc, out, err = hil(
        capsys, "sim", str(config), "--json", "-q", "--log-dir", str(tmp_path), *extra
    )
    assert rc == 0, err
    s = json.loads(out)
    return Path(s["log"]), s


def write_config(tmp_path: Path, base: str, name: str, edit: Callable[[dict], None]) -> Path:
    import yaml

    d = config_to_dict(load_config(CONFIGS / f"{base}.yaml"))
    d["name"] = name
    edit(d)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def check(capsys, path: Path, *extra: str) -> tuple[int, dict]:
    rc, out, err = hil(capsys, "replay", str(path), "--check", "--json", *extra)
    assert "Traceback" not in err
    return rc, json.loads(out)


def rewrite(src: Path, dst: Path, edit: Callable[[str, dict], dict | None]) -> None:
    """Copy ``src`` to ``dst`` with the mcap writer; ``edit(topic, record)`` returns the
    record to write (changed or not) or None to drop it. Metadata is copied too."""
    reader = LogReader(src)
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test rewrite")
        channels: dict[str, int] = {}
        for topic, (name, schema) in reader.channels().items():
            sid = w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            channels[topic] = w.register_channel(topic, "json", sid)
        for name, meta in reader.metadata().items():
            w.add_metadata(name, meta)
        for m in reader.messages():
            rec = edit(m.topic, m.record())
            if rec is not None:
                w.add_message(
                    channels[m.topic], m.log_time_ns, schemas.encode(rec), m.publish_time_ns
                )
        w.finish()


# ---- logs made by the daemon's code, with what a plain `hil sim` does not do ------------


class _SkippingLoop(ControlLoop):
    """The lockstep loop with overruns at given cycles: ``skips`` {n: deadlines skipped}
    handed to the supervisor as ``ControlLoop._skip_passed`` would (SYNC's seq jumps)."""

    skips: dict[int, int] = {}

    def _cycles(self) -> None:
        t0 = self.clock.now_ns()
        self._next_hb_ns = t0
        n = 0
        while not self._ended(n):
            skipped = self.skips.get(n, 0)
            n += skipped
            self._cycle(t0, n, skipped)
            n += 1


class _ScriptedDesk(OperatorDesk):
    """An operator at fixed cycles: ``script`` {n: act(loop, n)}, applied at the cycle
    boundary where ``OperatorDesk.apply`` runs the socket's requests."""

    def __init__(self, script: dict[int, Callable[[ControlLoop, int], None]]):
        super().__init__()
        self.script = script

    @property
    def pending(self) -> bool:
        return True

    def apply(self, loop: ControlLoop, n: int) -> None:
        act = self.script.pop(n, None)
        if act is not None:
            act(loop, n)


def set_values(values: dict) -> Callable[[ControlLoop, int], None]:
    """``hil ctl set`` as the desk applies it (operator._change): validated, built, swapped."""

    def act(loop: ControlLoop, n: int) -> None:
        new, changed = apply_set(loop.cfg, values)
        law = build_law(new.controller, new.timing.period_s)
        loop.apply_config(new, law, build_limits(new.limits), changed, n, source="test")

    return act


def supervisor_act(name: str) -> Callable[[ControlLoop, int], None]:
    def act(loop: ControlLoop, n: int) -> None:
        getattr(loop.supervisor, name)("test")
        loop.log_events(loop.supervisor.take_events())

    return act


def daemon_log(
    tmp_path: Path,
    cfg,
    *,
    skips: dict[int, int] | None = None,
    script: dict | None = None,
    tamper=None,
    state: str = "finished",
) -> Path:
    """A lockstep run of ``cfg`` logged as ``hil sim`` logs it, with overruns (``skips``),
    an operator (``script``) and a tampered rig (``tamper``)."""
    sink = open_sink(tmp_path, cfg.logging, run_name=cfg.name, metadata={"role": "test"})
    sink.put(CONFIG, config_record(cfg, source="test"), 0)
    loop_cls = type("Loop", (_SkippingLoop,), {"skips": dict(skips or {})})
    serve = None
    if script is not None:

        @contextlib.contextmanager
        def serve(loop):
            loop.desk = _ScriptedDesk(dict(script))
            yield

    saved = inprocess_rig.ControlLoop
    inprocess_rig.ControlLoop = loop_cls
    try:
        sim = inprocess_rig.run_sim(cfg, sink, serve=serve, tamper=tamper)
    finally:
        inprocess_rig.ControlLoop = saved
        res = sink.close()
    assert sim.result.state == state, sim.result.reason
    return Path(res.path)


def _drop_encoder_at(seqs: set[int]):
    """A tamper that drops the ENCODER answering SYNC(n) for n in ``seqs`` (seq low byte)."""
    low = {s & 0xFF for s in seqs}
    seen: dict[int, int] = {}

    def tamper(msg):
        if msg.arbitration_id == 0x121:
            b = msg.data[6]
            seen[b] = seen.get(b, 0) + 1
            if b in low and seen[b] == 1:
                return None
        return msg

    return tamper


@pytest.fixture(scope="module")
def saturating(tmp_path_factory) -> Path:
    """The paper's gains (chatter at the torque limit), the drive's own limit below the
    daemon's (its saturation bit set), overruns (one of 10 deadlines, the limit) and three
    missing ENCODERs."""
    tmp = tmp_path_factory.mktemp("saturating")

    def edit(d: dict) -> None:
        d["rig"]["drive"]["limit"] = 2.5
        d["duration_s"] = 0.8

    cfg = load_config(write_config(tmp, "ma_hori_paper", "paper_skips", edit))
    return daemon_log(
        tmp, cfg, skips={100: 1, 250: 4, 400: 10}, tamper=_drop_encoder_at({30, 31, 120})
    )


@pytest.fixture(scope="module")
def operated(tmp_path_factory) -> Path:
    """A lockstep run with two run-time changes, a stop (ramp, stopped) and a re-arm."""
    tmp = tmp_path_factory.mktemp("operated")

    def edit(d: dict) -> None:
        d["duration_s"] = 1.5
        d["operation"]["stop_ramp_rad_s2"] = 1000.0

    cfg = load_config(write_config(tmp, "ma_hori_stable", "operated", edit))
    script = {
        300: set_values({"controller.kp": 0.4}),
        600: supervisor_act("stop"),
        900: supervisor_act("arm"),
        1100: set_values({"controller.ki": cfg.controller.ki * 0.8}),
    }
    return daemon_log(tmp, cfg, script=script, skips={1000: 3})


# ---- passes ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["ma_hori_stable", "dulf_dc_motor", "dulf_modular_servo"])
def test_check_passes_on_a_fresh_sim_log(capsys, tmp_path, name):
    log, s = sim_log(capsys, tmp_path, CONFIGS / f"{name}.yaml", "--duration", "1.0")
    rc, out = check(capsys, log)
    assert rc == 0 and out["ok"], out
    assert out["compared"] == s["cycles"] == out["replayed"]
    assert out["mismatched"] == 0 and out["first_mismatch"] is None


def test_check_passes_with_saturation_skipped_deadlines_and_missing_encoders(capsys, saturating):
    cycles = list(LogReader(saturating).records(CYCLE))
    # the log really holds what the rules are about
    assert sum(r["skipped_cycles"] for r in cycles) == 15
    assert sum(r["encoder_missing"] for r in cycles) == 3
    assert any(r["drive_saturated"] for r in cycles) and any(r["saturated"] for r in cycles)
    rc, out = check(capsys, saturating)
    assert rc == 0 and out["ok"], out
    assert out["compared"] == len(cycles)


def test_check_passes_across_run_time_changes_a_stop_and_a_re_arm(capsys, operated):
    reader = LogReader(operated)
    revs = list(reader.records(CONFIG))
    assert [(r["revision"], r.get("seq")) for r in revs] == [(0, None), (1, 300), (2, 1100)]
    states = [r["state"] for r in reader.records(CYCLE)]
    assert "stopping" in states and "stopped" in states
    assert states.index("running", states.index("stopped")) == 900  # re-armed there
    rc, out = check(capsys, operated)
    assert rc == 0 and out["ok"], out
    assert out["revisions_applied"] == [0, 1, 2]


def test_the_window_limits_what_is_compared_not_what_is_re_run(capsys, tmp_path, operated):
    bad = tmp_path / "bad.mcap"
    rewrite(operated, bad, _alter(CYCLE, 200, "command_applied", 1e-3))
    rc, out = check(capsys, bad, "--start", "seq:500")
    assert rc == 0 and out["ok"], out  # seq 200 is outside the window
    n = sum(1 for _ in LogReader(bad).records(CYCLE))
    assert out["replayed"] == n and out["compared"] == n - 500  # seq 0..499 are the first 500
    rc, out = check(capsys, bad, "--end", "seq:250")
    assert rc == 1 and out["first_mismatch"]["seq"] == 200


def _rig_fault_at(seq: int):
    """ENCODER(seq) says the rig's watchdog tripped and its fault latched."""
    import can

    def tamper(msg):
        if msg.arbitration_id == 0x121 and msg.data[6] == seq:
            data = bytearray(msg.data)
            data[7] |= 0b110
            return can.Message(arbitration_id=0x121, is_extended_id=False, data=bytes(data))
        return msg

    return tamper


@pytest.mark.parametrize("why", ["stall", "rig fault"])
def test_check_passes_on_a_run_that_faults_after_or_before_the_step(capsys, tmp_path, why):
    """A stall trips after the controller's step (the record keeps its raw output and
    integral, command 0); a rig fault before it (both 0)."""

    def edit(d: dict) -> None:
        d["duration_s"] = 0.3
        if why == "stall":
            d["limits"]["stall_s"] = 0.05

    cfg = load_config(write_config(tmp_path, "ma_hori_paper", "faulted", edit))
    tamper = _rig_fault_at(150) if why == "rig fault" else None
    log = daemon_log(tmp_path, cfg, tamper=tamper, state="fault")
    last = list(LogReader(log).records(CYCLE))[-1]
    assert last["state"] == "fault" and last["command_applied"] == 0.0
    assert (last["command_raw"] != 0.0) == (why == "stall")
    rc, out = check(capsys, log)
    assert rc == 0 and out["ok"], out


# ---- fails ------------------------------------------------------------------------------


def _alter(topic: str, seq: int, key: str, by: float):
    def edit(t: str, rec: dict) -> dict:
        if t == topic and rec.get("seq") == seq:
            rec[key] = rec[key] + by
        return rec

    return edit


@pytest.mark.parametrize("key", ["command_applied", "command_raw", "integrator_state"])
def test_one_command_altered_by_1e_3_fails_naming_its_seq(capsys, tmp_path, saturating, key):
    bad = tmp_path / "bad.mcap"
    rewrite(saturating, bad, _alter(CYCLE, 333, key, 1e-3))
    rc, out = check(capsys, bad)
    assert rc == 1 and not out["ok"]
    assert out["mismatched"] == 1
    first = out["first_mismatch"]
    assert (first["seq"], first["field"]) == (333, key)
    assert first["difference"] == pytest.approx(1e-3, rel=1e-6)
    assert out["largest_difference"] == first
    rc, text, _ = hil(capsys, "replay", str(bad), "--check")
    assert rc == 1 and "first mismatch: seq 333" in text


def test_a_dropped_config_revision_fails_at_its_seq_with_a_hint(capsys, tmp_path, operated):
    bad = tmp_path / "no-rev1.mcap"
    rewrite(operated, bad, lambda t, r: None if t == CONFIG and r["revision"] == 1 else r)
    rc, out = check(capsys, bad)
    assert rc == 1 and out["first_mismatch"]["seq"] == 300
    assert any("config revision 1 is missing" in h for h in out["hints"]), out["hints"]
    last = tmp_path / "no-rev2.mcap"  # the last one: no gap in the numbers, the events tell
    rewrite(operated, last, lambda t, r: None if t == CONFIG and r["revision"] == 2 else r)
    rc, out = check(capsys, last)
    assert rc == 1 and out["first_mismatch"]["seq"] == 1100
    assert any("revision 2 (seq 1100) is named in /hil/events" in h for h in out["hints"])


def test_a_dropped_cycle_record_stops_the_check_naming_the_gap(capsys, tmp_path, saturating):
    bad = tmp_path / "gap.mcap"
    rewrite(saturating, bad, lambda t, r: None if t == CYCLE and r["seq"] == 200 else r)
    rc, out = check(capsys, bad)
    assert rc == 1 and out["mismatched"] == 0
    assert any("between seq 199 and 201" in h for h in out["hints"]), out["hints"]


def test_a_reset_not_done_on_re_arming_would_be_found(capsys, tmp_path, operated):
    """The re-armed run starts from rest: a log whose commands after the re-arm continued
    the old integral instead must fail (the check does reset; here the log is changed)."""
    cycles = list(LogReader(operated).records(CYCLE))
    states = [r["state"] for r in cycles]
    first = cycles[states.index("running", states.index("stopped"))]
    bad = tmp_path / "no-reset.mcap"
    rewrite(operated, bad, _alter(CYCLE, first["seq"], "integrator_state", 0.5))
    rc, out = check(capsys, bad)
    assert rc == 1 and out["first_mismatch"]["seq"] == first["seq"]


# ---- bad input and modes ------------------------------------------------------------------


def test_bad_input_exits_2_with_a_clear_line(capsys, tmp_path, saturating):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    for argv, words in (
        ([str(tmp_path / "none.mcap"), "--check"], "no such log"),
        ([str(junk), "--check"], "not an MCAP"),
        ([str(saturating), "--check", "--start", "soon"], "--start 'soon'"),
        ([str(saturating), "--check", "--topics", "/can/rx"], "--topics"),
        ([str(saturating)], "choose exactly one"),
    ):
        rc, _, err = hil(capsys, "replay", *argv)
        assert rc == 2 and words in err and "Traceback" not in err, (argv, err)
    no_cfg = tmp_path / "no-config.mcap"
    rewrite(saturating, no_cfg, lambda t, r: None if t == CONFIG else r)
    rc, _, err = hil(capsys, "replay", str(no_cfg), "--check")
    assert rc == 2 and "revision 0" in err


def test_bus_is_one_of_the_exclusive_modes(capsys, saturating):
    rc, _, err = hil(capsys, "replay", str(saturating), "--bus", "virtual:x", "--check")
    assert rc == 2 and "choose exactly one" in err


def test_same_bits_tells_signed_zeros_apart_and_matches_nans():
    assert same_bits(0.0, 0.0) and not same_bits(-0.0, 0.0)
    assert same_bits(float("nan"), float("nan")) and not same_bits(None, 0.0)
    assert not same_bits(1.0, 1.0 + 2**-52)


def test_a_revision_config_round_trips_to_the_same_controller_config(operated):
    """What the check rebuilds each revision from: the logged dict parses back to a config
    equal to the one that ran (config_to_dict round-trips)."""
    revs = list(LogReader(operated).records(CONFIG))
    cfg1 = parse_config(schemas.config_from_log(revs[1]["config"]))  # the logged form's inverse
    assert cfg1.controller.kp == 0.4
    assert schemas.config_to_log(config_to_dict(cfg1)) == revs[1]["config"]


def test_check_cycles_against_the_supervisor_itself_with_flipping_saturation():
    """Records built from ``Supervisor.step`` (the reference) for measurements whose drive
    saturation bit flips at the overruns and across missing samples: the re-run matches."""
    from hil.daemon.cycle import Measurement, RigStatus, Supervisor
    from hil.replay.check import Revision, check_cycles

    cfg = load_config(CONFIGS / "ma_hori_stable.yaml")
    sup = Supervisor.from_config(cfg, armed=True)
    sat, on = int(RigStatus.DRIVE_SATURATED), int(RigStatus.ENABLED)
    recs, n, count = [], 0, 0
    for i in range(400):
        skipped = 3 if i % 37 == 36 else 0
        n += skipped
        count += 3 + (i % 5)
        status = on | (sat if (i // 7) % 2 else 0)  # flips every 7 cycles
        m = None if i % 53 == 52 else (count, (n * 1000) & 0xFFFF, status)
        step = sup.step(n, None if m is None else Measurement(*m), skipped=skipped, setpoint=4.0)
        recs.append(
            {
                "seq": n,
                "state": str(step.state),
                "speed_rad_s": step.speed_rad_s,
                "encoder_status": step.status,
                "setpoint_rad_s": step.setpoint_rad_s,
                "skipped_cycles": skipped,
                "command_applied": step.command.value,
                "command_raw": step.command_raw,
                "integrator_state": step.integrator_state,
            }
        )
        n += 1
    flips = [
        r
        for p, r in zip(recs, recs[1:], strict=False)
        if r["skipped_cycles"] and (p["encoder_status"] ^ r["encoder_status"]) & sat
    ]
    assert flips and {r["state"] for r in recs} == {"running"}
    res = check_cycles(((r, True) for r in recs), [Revision(0, 0, cfg)])
    assert res.ok and res.compared == 400, (res.first, res.problems)


@pytest.mark.skipif(
    platform.machine() != "x86_64" or "OPENBLAS_CORETYPE" in os.environ,
    reason="needs x86-64 (OpenBLAS's Prescott kernel) and no kernel pinned here",
)
def test_a_log_from_another_blas_kernel_fails_with_the_last_bits_hint(capsys, tmp_path):
    """The GL sums are np.dot: another OpenBLAS kernel rounds them in another order. A log
    made under Prescott's kernel passes under it and fails here (if this machine's default
    kernel is another one) with the hint that says so: no exactness across CPUs today."""
    env = {**os.environ, "OPENBLAS_CORETYPE": "Prescott"}
    cmd = [sys.executable, "-m", "hil", "sim", str(CONFIGS / "ma_hori_stable.yaml")]
    cmd += ["--json", "-q", "--duration", "1.5", "--log-dir", str(tmp_path)]
    made = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT, check=True)
    log = json.loads(made.stdout)["log"]
    again = subprocess.run(
        [sys.executable, "-m", "hil", "replay", log, "--check", "--json"],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert again.returncode == 0, again.stdout
    rc, out = check(capsys, Path(log))
    if rc == 0:
        pytest.skip("this machine's default OpenBLAS kernel rounds as Prescott's does")
    assert out["largest_difference"]["difference"] < 1e-12
    assert any("last bits" in h and "BLAS kernel" in h for h in out["hints"]), out["hints"]
