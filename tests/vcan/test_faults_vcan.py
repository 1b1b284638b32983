"""Fault injection on vcan (issue 13): the daemon on vcan0, the emulator on vcan1, a relay
(tests/vcan/relay.py) between them that drops, delays, duplicates, reorders and injects.

Each case states its expected outcome and checks it from the daemon's MCAP (hil.mcapio) and
from the emulator's side: the relay's taps note what the emulator said (its ENCODER status,
its EMCY and HEARTBEAT, before any rule) and what it was given (every COMMAND delivered), on
CLOCK_MONOTONIC like the daemon's ``t_*_ns``; the emulator's own counters come at its exit.

One relay, one emulator and one operated daemon (``--ctl-socket``) are shared by the cases
that the daemon survives (each FAULT is reset and the daemon re-armed); the cases that end a
daemon run a one-shot ``hil run --arm`` each. T = 50 ms (PERIOD_S: what the loaded VM holds).
Each case prints a row of the closing table (docs/faults.md) as ``FAULT-ROW {json}``.

Accounting of a window (no wall-clock bound is asserted): a cycle without its ENCODER is
either one the relay dropped (or held: delay, reorder) or one the relay delivered late (the
VM's own lateness, counted and reported), never anything else; every dropped one is missing.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from drivers.protocol import COMMAND, EMCY, ENCODER, HEARTBEAT, SYNC, Protocol
from hil.mcapio import LogReader, is_complete, recover, recovered_path
from hil.mcapio.topics import CYCLE, EVENTS
from tests.vcan import relay, warm
from tests.vcan.conftest import in_vm
from tests.vcan.test_daemon_vcan import (
    ROOT,
    Watcher,
    _ctl,
    _default_stop_signals,
    finish,
    stop,
)
from tests.vcan.warm import WarmProcess

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(
        os.environ.get("HIL_VCAN_FAULTS", "1") == "0",
        reason="HIL_VCAN_FAULTS=0: the fault-injection suite (part of `make test`) was asked off",
    ),
]

PROTO = Protocol()
IDS = PROTO.ids
#: the daemon's period: 200 ms by default, what a software-emulated VM on a loaded 2-core host
#: held through two relay hops (measured under load average 12-14: at 50 ms with the
#: three-inertia rig 8 of 129 cycles had their ENCODER in time; at 50 ms with the DC motor the
#: loop ran 3.5 cycles/s, skipping most deadlines); HIL_FAULTS_PERIOD_S sets another (the bounds below
#: scale with it; scripts/vcan_suite.sh passes it into the VM: try 0.02 on a quiet host)
PERIOD_S = float(os.environ.get("HIL_FAULTS_PERIOD_S", "0.2"))
ENCODER_TIMEOUT_S = 0.8 * PERIOD_S
MAX_MISSED = 20  # > the deadlines a 200 ms SIGSTOP skips
WATCHDOG_S = 40 * PERIOD_S  # the emulator's command watchdog
HEARTBEAT_TIMEOUT_S = 2 * MAX_MISSED * PERIOD_S  # a silent rig: the ENCODER rule trips first
START_S = 600.0
RELAY = Path(relay.__file__)
PLANT_CONFIG = ROOT / "configs" / "dulf_dc_motor.yaml"
#: what the relay notes of every frame: the emulator's ENCODER (seq, status), HEARTBEAT and
#: EMCY as it sent them; every COMMAND (seq, mode, flags) as the emulator received it
TAPS = [
    {"dir": "b2a", "id": IDS[ENCODER], "mask": "000000000000ffff"},
    {"dir": "b2a", "id": IDS[HEARTBEAT], "mask": "ffff"},
    {"dir": "b2a", "id": IDS[EMCY], "mask": "ffff"},
    {"dir": "a2b", "id": IDS[COMMAND], "mask": "00000000ffffffff"},
]
ROWS: list[dict] = []
T0 = time.monotonic()


def progress(what: str) -> None:
    """A line on stderr with the time since the module was imported (the VM is slow: where
    did the time go)."""
    print(f"[faults +{time.monotonic() - T0:6.1f} s] {what}", file=sys.stderr, flush=True)


def row(case: str, injected: str, detected, zero_input, lost: str, exit_status) -> None:
    """One row of the closing table, printed for docs/faults.md (values as measured)."""
    r = {"case": case, "injected": injected, "detected_cycles": detected}
    r.update(zero_input_cycles=zero_input, data_lost=lost, exit_status=exit_status)
    ROWS.append(r)
    print("FAULT-ROW " + json.dumps(r), flush=True)


# ---- the bench: relay, emulator, operated daemon ---------------------------------------


@dataclass
class Bench:
    tmp: Path
    channels: tuple[str, str]
    relay: subprocess.Popen | None = None
    warm: subprocess.Popen | None = None
    emu: WarmProcess | None = None
    daemon: WarmProcess | None = None
    emu_stats: list[Path] = field(default_factory=list)
    one_shots: list[WarmProcess] = field(default_factory=list)

    @property
    def control(self) -> Path:
        return self.tmp / "relay.sock"

    @property
    def actions_path(self) -> Path:
        return self.tmp / "relay-actions.jsonl"

    starter: Path | None = None  #: the warm starter's socket

    def spawn(self, entry: str, *argv: str, cgroup: Path | None = None) -> WarmProcess:
        """``hil ARGV`` or the emulator, forked from the warm starter (tests/vcan/warm.py);
        ``cgroup``: started inside that cgroup v2 group."""
        argv = [str(a) for a in argv]
        return WarmProcess(self.starter, entry, argv, self.tmp, ROOT, cgroup=cgroup)

    @property
    def sock(self) -> Path:
        return self.tmp / "ctl.sock"

    def config(self, name: str, **extra) -> Path:
        """The DC motor of Dulf et al. (its plant costs 0.1 ms of host CPU per 50 ms SYNC;
        the three-inertia rig 1.8 ms, which the VM makes longer than the ENCODER timeout)."""
        data = yaml.safe_load(PLANT_CONFIG.read_text())
        data["name"] = name
        data["bus"] = {"interface": "socketcan", "channel": self.channels[0]}
        data["rig"].update(watchdog_s=WATCHDOG_S, sync_timeout_s=5.0)
        data["timing"].update(
            period_s=PERIOD_S, encoder_timeout_s=ENCODER_TIMEOUT_S, max_missed_cycles=MAX_MISSED
        )
        data["logging"] = {"dir": str(self.tmp / "logs")}
        data["operation"] = {"rig_heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S}
        data["setpoint"] = {"steps": [[0.0, 10.0]]}
        data["logging"]["flush_interval_s"] = 0.25
        for key, value in extra.items():
            data.setdefault(key, {}).update(value)
        cfg = self.tmp / f"{name}.yaml"
        cfg.write_text(yaml.safe_dump(data))
        return cfg

    def emu_config(self) -> Path:
        cfg = self.config("emulator")
        data = yaml.safe_load(cfg.read_text())
        data["bus"]["channel"] = self.channels[1]
        cfg.write_text(yaml.safe_dump(data))
        return cfg

    def set(self, rules=(), inject=()) -> dict:
        return relay.request(
            self.control, {"op": "set", "rules": list(rules), "inject": list(inject), "taps": TAPS}
        )

    def counts(self) -> dict:
        return relay.request(self.control, {"op": "snapshot"})["counts"]

    def actions(self, t0_ns: int, t1_ns: int | None = None) -> list[dict]:
        relay.request(self.control, {"op": "snapshot"})  # flushes the file
        return relay.read_actions(self.actions_path, t0_ns, t1_ns)

    def start_emulator(self) -> None:
        stats = self.tmp / f"emulator-{len(self.emu_stats)}.json"
        self.emu_stats.append(stats)
        watcher = Watcher(self.channels[0], HEARTBEAT)  # through the relay: both are up
        try:
            self.emu = self.spawn(
                "emulator",
                self.emu_config(),
                "--no-state-log",
                "-q",
                "--boot-file",
                self.tmp / "boot",
                "--lockstep",
                "--stats-json",
                stats,
            )
            watcher.wait(HEARTBEAT)
        finally:
            watcher.close()

    def status(self) -> dict:
        return _ctl(self.sock, cmd="status")

    def wait_state(self, want: str, timeout: float = START_S) -> dict:
        end = time.monotonic() + timeout
        told = time.monotonic()
        while time.monotonic() < end:
            st = self.status()
            if st["state"] == want:
                return st
            if time.monotonic() - told > 30:  # where a slow start is
                told = time.monotonic()
                stats = {k: st["stats"][k] for k in ("encoder_missing", "stale_encoder")}
                progress(f"waiting for {want}: {st['state']}, {st['cycles']} cycles, {stats}")
            time.sleep(0.05)
        raise AssertionError(f"state {want} not reached within {timeout} s (last: {st})")

    def wait_cycles(self, n: int) -> None:
        end = self.status()["cycles"] + n
        time.sleep(0.9 * n * PERIOD_S)  # no polling while the loop has the cores
        while self.status()["cycles"] < end:
            time.sleep(0.5)

    def rearm(self, attempts: int = 4) -> None:
        """Back to running after a FAULT: reset (to init), ready, arm; again if arming ends
        in FAULT. Arming clears the rig's latched fault with reset edges judged on the held
        measurement: in the loaded VM most ENCODERs come late, so the three edges can pass
        before a fresh status shows the fault cleared ("rig fault does not clear after 3
        reset edges"; seen after the rig's watchdog trip). An operator arms again."""
        assert _ctl(self.sock, cmd="reset")["ok"]
        self.arm(attempts)

    def running(self) -> None:
        """A case starts from running: a FAULT the last one left (the VM's own lateness on a
        loaded host can make 21 ENCODERs in a row late) is reset and re-armed, and said."""
        st = self.status()
        if st["state"] != "running":
            progress(
                f"not running at the start of a case ({st['state']}: {st.get('cause')}): re-armed"
            )
            self.rearm()

    def arm(self, attempts: int = 4) -> None:
        """From ready to running; a FAULT while arming (see :meth:`rearm`) is reset and the
        arm tried again, up to ``attempts`` times."""
        for attempt in range(1, attempts + 1):
            self.wait_state("ready", 120)
            assert _ctl(self.sock, cmd="arm")["ok"]
            end = time.monotonic() + 120
            while (st := self.status())["state"] not in ("running", "fault"):
                assert time.monotonic() < end, st
                time.sleep(0.2)
            if st["state"] == "running":
                return
            progress(f"arming attempt {attempt} ended in fault: {st['cause']}")
            assert _ctl(self.sock, cmd="reset")["ok"]
        raise AssertionError(f"not running after {attempts} arming attempts: {st}")

    def log(self) -> Path:
        return Path(self.status()["log"]["path"])


@pytest.fixture(scope="module")
def bench(vcan_pair, tmp_path_factory):
    b = Bench(tmp_path_factory.mktemp("faults"), vcan_pair)
    b.warm, b.starter = warm.starter(b.tmp, ROOT)
    b.relay = subprocess.Popen(
        [sys.executable, str(RELAY), "--a", vcan_pair[0], "--b", vcan_pair[1]]
        + ["--control", str(b.control), "--actions", str(b.actions_path)],
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=_default_stop_signals,
    )
    end = time.monotonic() + 2 * START_S  # the starter's imports: 585 s at host load 11
    try:
        for path, proc in ((b.control, b.relay), (b.starter, b.warm)):
            while not path.exists() and time.monotonic() < end and proc.poll() is None:
                time.sleep(0.1)
        end = time.monotonic() + START_S  # each step of the start has its own
        b.set()
        progress("relay and warm starter up")
        b.start_emulator()
        progress("emulator up")
        end = time.monotonic() + START_S
        b.daemon = b.spawn(
            "hil", "run", b.config("operated"), "--json", "-q", "--ctl-socket", b.sock
        )
        while not b.sock.exists() and time.monotonic() < end and b.daemon.poll() is None:
            time.sleep(0.1)
        progress(f"daemon's control socket up (exit {b.daemon.poll()})")
        b.wait_state("ready")
        progress("daemon ready")
        b.arm()
        progress("daemon running")
        yield b
    finally:
        for p in (b.daemon, b.emu):
            if p is not None:
                stop(p)
        for p in (b.relay, b.warm):
            if p is not None:
                stop(p)
        print("FAULT-TABLE " + json.dumps(ROWS), flush=True)


@pytest.fixture(autouse=True)
def _reap_one_shots(bench):
    """A one-shot daemon left running by a failed case is killed: the next needs the rig."""
    yield
    while bench.one_shots:
        p = bench.one_shots.pop()
        if p.poll() is None:
            p.kill()
            p.wait()


# ---- reading a window back -------------------------------------------------------------


def cycles_between(path: Path, t0_ns: int, t1_ns: int, timeout_s: float = 120.0) -> list[dict]:
    """The cycle records of [t0_ns, t1_ns), once the log has them all: the writer, a process
    of its own, runs behind the loop in a loaded VM (a first read once had 15 of 80)."""
    end = time.monotonic() + timeout_s
    while True:
        time.sleep(0.5)  # past the writer's 0.25 s flush
        cyc = list(LogReader(path).records(CYCLE))
        if (cyc and cyc[-1]["t_sync_ns"] >= t1_ns) or time.monotonic() > end:
            return [c for c in cyc if t0_ns <= c["t_sync_ns"] < t1_ns]


def events_between(path: Path, first_seq: int) -> list[str]:
    """Messages of /hil/events logged at or after the cycle ``first_seq`` (by file order: a
    cycle's events come before its record, so from the record of the cycle before it)."""
    out, seen = [], False
    for m in LogReader(path).messages([CYCLE, EVENTS]):
        rec = m.record()
        if m.topic == CYCLE:
            seen = seen or rec["seq"] >= first_seq - 1
        elif seen:
            out.append(rec["message"])
    return out


def unwrap(low: int, t_ns: int, cyc: list[dict], bits: int = 8) -> int | None:
    """A frame's seq (its low ``bits``) as the cycle it belongs to: the last SYNC sent
    before ``t_ns`` is that cycle or a later one."""
    before = [c["seq"] for c in cyc if c["t_sync_ns"] <= t_ns]
    if not before:
        return None
    near = before[-1]
    return near - ((near - low) % (1 << bits))


def encoder_seq(a: dict, cyc: list[dict]) -> int | None:
    return unwrap(a["data"][6], a["t_ns"], cyc)


def command_of(a: dict) -> tuple[int, int, int]:
    """(seq, mode, enable) of a COMMAND the relay noted."""
    d = a["data"]
    return int.from_bytes(d[4:6], "little"), d[6], d[7] & 1


def of(actions: list[dict], action: str, direction: str, name: str) -> list[dict]:
    return [
        a
        for a in actions
        if a["action"] == action and a["dir"] == direction and a.get("id") == IDS[name]
    ]


@dataclass
class Window:
    t0_ns: int
    t1_ns: int
    cyc: list[dict]
    actions: list[dict]
    before: dict
    after: dict
    relay_counts: dict  # what the relay did while the rules were on
    pre_missing: int = 0  # missing ENCODERs of the 3 periods before t0


def counted(w: Window, key: str) -> int:
    return w.relay_counts.get(key, 0)


def window(b: Bench, cycles: int, rules=(), inject=()) -> Window:
    """The rules on for ``cycles`` cycles, then 0.5 s clean; the cycles and actions of it."""
    b.running()
    before = b.status()["stats"]
    t0 = time.monotonic_ns()
    c0 = b.set(rules, inject)["counts"]
    b.wait_cycles(cycles)
    c1 = b.set()["counts"]
    time.sleep(0.5)  # late frames land, the counters settle
    after = b.status()["stats"]
    t1 = time.monotonic_ns()
    diff = {k: v - c0.get(k, 0) for k, v in c1.items()}
    every = cycles_between(b.log(), t0 - round(3 * PERIOD_S * 1e9), t1)
    cyc = [c for c in every if c["t_sync_ns"] >= t0]
    progress(f"window of {cycles} cycles read back ({len(cyc)} records)")
    w = Window(t0, t1, cyc, b.actions(t0, t1), before, after, diff)
    w.pre_missing = sum(1 for c in every if c["t_sync_ns"] < t0 and c["encoder_missing"])
    return w


def stale_matches(w: Window, expected: int, late: set[int]) -> None:
    """The daemon's stale_encoder count over the window's status snapshots equals the
    copies and late answers of the window's cycles, give or take the late answers at its
    edges (a cycle just before t0 answered after the first snapshot; one of the last three
    answered after the second)."""
    got = delta(w, "stale_encoder")
    edges = w.pre_missing + len(late & {c["seq"] for c in w.cyc[-3:]})
    assert expected - edges <= got <= expected + edges, (got, expected, edges)


def account(w: Window) -> dict:
    """Every missing ENCODER is one the relay held back (drop, delay, reorder) or delivered
    late; every dropped one is missing. Returns the sets."""
    missing = {c["seq"] for c in w.cyc if c["encoder_missing"]}
    seqs = {c["seq"] for c in w.cyc}
    held = {
        act: {s for a in of(w.actions, act, "b2a", ENCODER) if (s := encoder_seq(a, w.cyc)) in seqs}
        for act in ("drop", "delay", "reorder", "duplicate")
    }
    answered = {encoder_seq(a, w.cyc) for a in of(w.actions, "tap", "b2a", ENCODER)}
    assert held["drop"] <= missing, f"dropped but not missing: {held['drop'] - missing}"
    late = missing - held["drop"] - held["delay"] - held["reorder"]
    assert late <= answered, f"missing, never held back, never answered: {late - answered}"
    return {"missing": missing, "late": late, **held}


def delta(w: Window, key: str) -> int:
    return w.after[key] - w.before[key]


# ---- cases the operated daemon survives -------------------------------------------------


def test_baseline_every_missing_encoder_was_answered_late(bench) -> None:
    """No rule: the daemon runs; a cycle without its ENCODER is only the VM's lateness."""
    w = window(bench, 40)
    acc = account(w)
    assert acc["drop"] == set() and all(c["state"] == "running" for c in w.cyc)
    row("baseline (no fault)", "nothing", "-", "-", f"{len(acc['late'])} late of {len(w.cyc)}", "-")


@pytest.mark.parametrize(
    ("label", "rule", "cycles"),
    [
        ("ENCODER dropped 1 %", {"drop": 0.01}, 150),
        ("ENCODER dropped 10 %", {"drop": 0.10}, 60),
        ("ENCODER dropped in bursts of 5", {"drop": 0.02, "burst": 5}, 100),
    ],
)
def test_dropped_encoders_are_counted_missing_and_never_fault(bench, label, rule, cycles) -> None:
    """Expected: every dropped ENCODER's cycle is marked missing (its count held, a COMMAND
    still sent), the daemon's counter grows by exactly the missing cycles, no FAULT (a
    burst of 5 is below timing.max_missed_cycles = 20)."""
    w = window(bench, cycles, [{"dir": "b2a", "id": IDS[ENCODER], **rule}])
    acc = account(w)
    relay_drops = len(of(w.actions, "drop", "b2a", ENCODER))
    assert relay_drops > 0 and len(acc["drop"]) == relay_drops
    assert delta(w, "encoder_missing") == len(acc["missing"])
    assert all(c["state"] == "running" for c in w.cyc)
    by_seq = {c["seq"]: c for c in w.cyc}
    for s in acc["drop"]:  # the count held
        if s - 1 in by_seq and not by_seq[s - 1]["encoder_missing"]:
            assert by_seq[s]["count"] == by_seq[s - 1]["count"]
        assert by_seq[s]["command_mode"] != 0  # still a COMMAND in the rig's own mode
    if rule.get("burst"):
        assert max(c["missed_in_a_row"] for c in w.cyc) >= 5
    row(
        label,
        f"{relay_drops} of {len(w.cyc)} dropped",
        "counted per cycle",
        "- (no fault)",
        f"{relay_drops} measurements (held)",
        "-",
    )


def test_encoder_delayed_half_a_period_arrives_within_the_timeout(bench) -> None:
    """Expected: 0.5 T is inside encoder_timeout_s (0.8 T): the cycles take their ENCODER
    0.5 T later; a miss is only the VM's lateness on top."""
    w = window(bench, 40, [{"dir": "b2a", "id": IDS[ENCODER], "delay_s": 0.5 * PERIOD_S}])
    acc = account(w)
    delayed = acc["delay"]
    got = [c for c in w.cyc if c["seq"] in delayed and not c["encoder_missing"]]
    assert delayed and got, "no delayed ENCODER made its cycle"
    for c in got:
        assert c["t_encoder_ns"] - c["t_sync_ns"] >= 0.5 * PERIOD_S * 1e9
    assert all(c["state"] == "running" for c in w.cyc)
    row(
        "ENCODER delayed 0.5 T",
        f"{len(delayed)} delayed 0.5 T",
        "-",
        "- (no fault)",
        f"{len(acc['missing'])} late of {len(w.cyc)}",
        "-",
    )


def test_duplicated_encoders_are_counted_stale_and_cost_nothing(bench) -> None:
    """Expected: the copy comes after its cycle took the first: counted stale_encoder, never
    a missing cycle of its own."""
    w = window(bench, 40, [{"dir": "b2a", "id": IDS[ENCODER], "duplicate": 0.2}])
    acc = account(w)
    dups = len(of(w.actions, "duplicate", "b2a", ENCODER))
    assert dups > 0
    # each copy and each late answer is one stale ENCODER
    stale_matches(w, dups + len(acc["late"]), acc["late"])
    assert all(c["state"] == "running" for c in w.cyc)
    row("ENCODER duplicated", f"{dups} copies", "counted stale", "- (no fault)", "none", "-")


def test_reordered_encoders_cost_their_cycle_and_are_counted_stale(bench) -> None:
    """Expected: an ENCODER held behind the next one misses its cycle (missing) and arrives
    as a stale one; the next cycle gets its own."""
    w = window(bench, 40, [{"dir": "b2a", "id": IDS[ENCODER], "reorder": 0.1}])
    acc = account(w)
    swapped = acc["reorder"]
    assert swapped and swapped <= acc["missing"]
    stale_matches(w, len(swapped) + len(acc["late"]), acc["late"])
    row(
        "ENCODER reordered",
        f"{len(swapped)} swapped",
        "counted missing + stale",
        "- (no fault)",
        f"{len(swapped)} measurements (held)",
        "-",
    )


def test_a_flood_of_foreign_frames_costs_no_measurement(bench) -> None:
    """Expected: 500 random frames/s (ids not ours) on both sides: the kernel filters drop
    them, no measurement is lost to them and no kernel queue overflows."""
    ours = sorted(IDS.values())
    flood = {"side": "both", "kind": "random", "rate_hz": 200, "exclude": ours}
    w = window(bench, 40, inject=[flood])
    acc = account(w)
    injected = counted(w, "toa:random:inject")
    assert counted(w, "tob:random:inject") == injected
    assert injected > 100
    assert acc["missing"] == acc["late"]
    assert w.after["bus"].get("rx_kernel_drops", 0) == w.before["bus"].get("rx_kernel_drops", 0)
    assert all(c["state"] == "running" for c in w.cyc)
    row(
        "flood of random frames",
        f"{injected} frames per side",
        "- (filtered)",
        "- (no fault)",
        f"{len(acc['late'])} late (not the flood's)",
        "-",
    )


def test_command_dropped_10_percent_the_rig_holds_its_input(bench) -> None:
    """Expected: the daemon cannot see a lost COMMAND; the rig holds its last input for that
    period; its watchdog (40 T) is far: no FAULT. No dropped COMMAND is among those
    delivered."""
    w = window(bench, 50, [{"dir": "a2b", "id": IDS[COMMAND], "drop": 0.1}])
    drops = of(w.actions, "drop", "a2b", COMMAND)
    delivered = {command_of(a)[0] for a in of(w.actions, "tap", "a2b", COMMAND)}
    assert drops and not {command_of(a)[0] for a in drops} & delivered
    assert all(c["state"] == "running" for c in w.cyc)
    row(
        "COMMAND dropped 10 %",
        f"{len(drops)} of {len(w.cyc)}",
        "not detectable",
        "- (no fault)",
        f"{len(drops)} commands (rig holds the last)",
        "-",
    )


def fault_case(b: Bench, rules, causes: tuple[str, ...], *, act=None, inject=()) -> dict:
    """A rule that must FAULT the daemon: when, why, and when the emulator's input was 0."""
    b.running()
    t0 = time.monotonic_ns()
    b.set(rules, inject)
    if act is not None:
        act()
    st = b.wait_state("fault", 120)
    b.set()
    time.sleep(0.5)
    t1 = time.monotonic_ns()
    cyc = cycles_between(b.log(), t0, t1)
    acts = b.actions(t0, t1)
    onset = cyc[0]["seq"]
    fault_seq = next(c["seq"] for c in cyc if c["state"] == "fault")
    zero = next(
        s
        for a in of(acts, "tap", "a2b", COMMAND)
        if (s := command_of(a))[0] >= onset and (s[1] == 0 or s[2] == 0)
    )[0]
    assert any(w in st["cause"] for w in causes), st
    assert any(st["cause"] in m for m in events_between(b.log(), onset))
    return {"onset": onset, "fault": fault_seq, "zero": zero, "cyc": cyc, "acts": acts, "st": st}


def test_encoder_delayed_two_periods_faults_after_max_missed(bench) -> None:
    """Expected: every ENCODER comes after its cycle's timeout: the (MAX_MISSED+1)-th cycle in
    a row without one FAULTs (mode 0 at once: the emulator is given mode 0 that cycle)."""
    rules = [{"dir": "b2a", "id": IDS[ENCODER], "delay_s": 2 * PERIOD_S}]
    f = fault_case(bench, rules, ("ENCODER",))
    first_missing = next(c["seq"] for c in f["cyc"] if c["encoder_missing"])
    detected = f["fault"] - first_missing + 1
    assert detected <= MAX_MISSED + 1
    assert f["zero"] == f["fault"]  # the FAULT cycle's own COMMAND is mode 0
    row(
        "ENCODER delayed 2 T",
        "every ENCODER + 2 T",
        detected,
        f["zero"] - first_missing + 1,
        "none (the log has every cycle)",
        "-",
    )
    bench.rearm()


def test_second_master_sync_is_detected_and_faults(bench) -> None:
    """Expected: a second master on the bus (the relay's SYNC on both sides, one per 2 T, its
    own count from 40000) reaches the daemon's socket, which SocketCAN never gives its own
    frames: counted ``foreign_sync``, an event, FAULT at the first one (that cycle's COMMAND
    is mode 0). Before this rule an answer to its SYNC whose low seq byte matched the
    cycle's was taken for the measurement."""
    second = {"side": "both", "kind": "counter", "id": IDS[SYNC], "rate_hz": 0.5 / PERIOD_S}
    second["start"] = 40000
    before = bench.status()["stats"]["foreign_sync"]
    f = fault_case(bench, [], ("another master",), inject=[second])
    injected = [a for a in f["acts"] if a["action"] == "inject" and a["dir"] == "toa"]
    first = injected[0]
    first_seq = int.from_bytes(bytes(first["data"][:2]), "little")
    assert f"seq {first_seq}" in f["st"]["cause"], (f["st"]["cause"], first_seq)
    assert bench.status()["stats"]["foreign_sync"] - before == len(injected)
    # the cycle running when it came, from the whole log: the relay may send it between the
    # window's start and the window's first SYNC (seen: 47 ms before it)
    onset = unwrap_cycle(first["t_ns"], list(LogReader(bench.log()).records(CYCLE)))
    ran = len([c for c in f["cyc"] if onset < c["seq"] <= f["fault"]])  # not seq jumps
    assert f["zero"] == f["fault"] and ran <= 1, (f["zero"], f["fault"], onset)
    events = events_between(bench.log(), f["onset"])
    assert any(f"another master's SYNC on the bus (seq {first_seq}; 1 so far)" in m for m in events)
    row(
        "second master's SYNC",
        f"{len(injected)} SYNCs, one per 2 T",
        ran + 1,
        ran + 1,
        "none",
        "-",
    )
    bench.rearm()


def unwrap_cycle(t_ns: int, cyc: list[dict]) -> int:
    """The cycle whose SYNC went last before ``t_ns``."""
    return [c["seq"] for c in cyc if c["t_sync_ns"] <= t_ns][-1]


def test_command_dropped_all_the_rig_watchdog_trips_and_the_daemon_faults(bench) -> None:
    """Expected: no COMMAND reaches the rig: its watchdog (40 cycles) trips, input to 0
    (its ENCODER says not enabled), its EMCY FAULTs the daemon."""
    rules = [{"dir": "a2b", "id": IDS[COMMAND], "drop": 1.0}]
    f = fault_case(bench, rules, ("EMCY", "watchdog"))
    encs = of(f["acts"], "tap", "b2a", ENCODER)
    off = next(a for a in encs if not a["data"][7] & 1)  # the emulator's own input off
    off_seq = encoder_seq(off, f["cyc"])
    assert off_seq is not None and off_seq - f["onset"] <= WATCHDOG_S / PERIOD_S + 2
    row(
        "COMMAND dropped (all)",
        "every COMMAND",
        f["fault"] - f["onset"] + 1,
        f"{off_seq - f['onset'] + 1} (the rig's watchdog)",
        "none",
        "-",
    )
    bench.rearm()


def test_emulator_hung_faults_on_missing_encoders_and_its_watchdog_zeroes_on_resume(
    bench,
) -> None:
    """Expected: SIGSTOP keeps the emulator's socket on the bus but nothing answers: FAULT at
    the 21st cycle without ENCODER; at SIGCONT the emulator's watchdog, expired, trips first
    (its input to 0) before it serves the queued frames."""
    emu = bench.emu
    t_stop = time.monotonic()
    stopped_ns: list[int] = []

    def stop() -> None:
        stopped_ns.append(time.monotonic_ns())
        emu.send_signal(signal.SIGSTOP)

    f = fault_case(bench, [], ("ENCODER",), act=stop)
    time.sleep(max(0.0, t_stop + 1.5 * WATCHDOG_S - time.monotonic()))  # its watchdog expires
    t_cont = time.monotonic_ns()
    emu.send_signal(signal.SIGCONT)
    time.sleep(2.0)
    acts = bench.actions(t_cont)
    emcy = of(acts, "tap", "b2a", EMCY)
    assert emcy, "the emulator did not trip on resume"
    # An answer made before the stop may go out after SIGCONT (the stop can land between the
    # answer and its send): it answers a SYNC the daemon sent before the stop. Every answer
    # to a SYNC that waited out the stop must say the input is off.
    cycles = list(LogReader(bench.log()).records(CYCLE))
    sync_ns = {c["seq"]: c["t_sync_ns"] for c in cycles}
    enabled = [a for a in of(acts, "tap", "b2a", ENCODER) if a["data"][7] & 1]
    late = [a for a in enabled if sync_ns.get(encoder_seq(a, cycles), 0) >= stopped_ns[0]]
    assert len(enabled) <= 1 and not late, (enabled, stopped_ns)
    first_missing = next(c["seq"] for c in f["cyc"] if c["encoder_missing"])
    row(
        "emulator hung (SIGSTOP)",
        "no answers",
        f["fault"] - first_missing + 1,
        "at resume: its watchdog",
        "none",
        "-",
    )
    bench.rearm()


def test_emulator_killed_then_restarted_the_new_boot_counter_is_seen(bench) -> None:
    """Expected: SIGKILL: FAULT at the 21st cycle without ENCODER (the rig's input is its own
    affair: a dead drive); a restarted emulator boots with the counter + 1, and the daemon
    logs the reboot (boot counter a -> a+1), reset and re-armed against it."""
    bench.running()
    t0 = time.monotonic_ns()
    bench.emu.kill()
    bench.emu.wait()
    st = bench.wait_state("fault", 120)
    assert "ENCODER" in st["cause"], st
    cyc = cycles_between(bench.log(), t0, time.monotonic_ns())
    first_missing = next(c["seq"] for c in cyc if c["encoder_missing"])
    fault_seq = next(c["seq"] for c in cyc if c["state"] == "fault")
    bench.start_emulator()
    boots = [a["data"][1] for a in of(bench.actions(0), "tap", "b2a", HEARTBEAT)]
    bench.rearm()
    events = events_between(bench.log(), fault_seq)
    assert any("rig rebooted" in m for m in events), events
    distinct = [x for i, x in enumerate(boots) if i == 0 or x != boots[i - 1]]
    assert len(distinct) >= 2 and (distinct[-1] - distinct[-2]) % 256 == 1, boots
    row(
        "emulator killed (SIGKILL)",
        "no answers",
        fault_seq - first_missing + 1,
        "the rig's own (dead)",
        "none",
        "-9 (emulator)",
    )
    row("emulator restarted", "boot counter + 1", "at its HEARTBEAT (event)", "-", "none", "-")


#: how long the daemon is stopped: 200 ms, the issue's figure for a 1 kHz loop (200 periods),
#: but at least 5 periods: at T = 200 ms a 200 ms stop is one period, which a sleeping loop
#: absorbs without skipping a deadline (the last run's case found no jump to judge: its
#: max() was the window's first record, with nothing before it)
SIGSTOP_S = max(0.2, 5 * PERIOD_S)


def test_daemon_sigstop_skips_deadlines_without_catch_up(bench) -> None:
    """Expected: the stopped daemon skips the deadlines it slept through (an overrun event, SYNC's
    seq jumps, counted toward the missed limit, 5 < 20: no FAULT), the rig's watchdog (40 T)
    does not trip."""
    bench.running()
    t0 = time.monotonic_ns()
    bench.daemon.send_signal(signal.SIGSTOP)
    time.sleep(SIGSTOP_S)
    bench.daemon.send_signal(signal.SIGCONT)
    t_cont = time.monotonic_ns()
    bench.wait_cycles(20)
    t1 = time.monotonic_ns()
    cyc = cycles_between(bench.log(), t0 - round(3 * PERIOD_S * 1e9), t1)
    jump = max(cyc, key=lambda c: c["skipped_cycles"])
    stopped_periods = (t_cont - t0) / (PERIOD_S * 1e9)
    assert SIGSTOP_S / PERIOD_S - 2 <= jump["skipped_cycles"] <= stopped_periods + 2, jump
    prev = next(c for c in reversed(cyc) if c["seq"] < jump["seq"])
    assert jump["seq"] - prev["seq"] == jump["skipped_cycles"] + 1  # no catch-up: a jump
    assert any("overrun" in m for m in events_between(bench.log(), prev["seq"]))
    assert all(c["state"] == "running" for c in cyc if c["t_sync_ns"] >= t0)
    assert not of(bench.actions(t0, t1), "tap", "b2a", EMCY)
    row(
        f"daemon SIGSTOP {SIGSTOP_S * 1e3:.0f} ms",
        "SIGSTOP, SIGCONT",
        f"{jump['skipped_cycles']} skipped (event)",
        "- (no fault)",
        f"{jump['skipped_cycles']} cycles never run",
        "-",
    )


@pytest.mark.skipif(not in_vm(), reason="steps the machine's wall clock: inside the VM only")
def test_wall_clock_stepped_an_hour_only_the_log_stamps_notice(bench) -> None:
    """Expected: the loop runs on CLOCK_MONOTONIC: no overrun, no skipped deadline, no FAULT;
    the log's wall-clock stamps (MCAP log time) jump by an hour."""
    assert in_vm()  # never on a host
    t0 = time.monotonic_ns()
    before = bench.status()["stats"]
    bench.wait_cycles(10)
    subprocess.run(["date", "-s", "+1 hour"], check=True, capture_output=True)
    try:
        bench.wait_cycles(25)
    finally:
        subprocess.run(["date", "-s", "-1 hour"], check=True, capture_output=True)
    bench.wait_cycles(10)
    t1 = time.monotonic_ns()
    after = bench.status()["stats"]
    time.sleep(0.6)
    msgs = [
        m for m in LogReader(bench.log()).messages([CYCLE]) if t0 <= m.record()["t_sync_ns"] < t1
    ]
    steps = [b.log_time_ns - a.log_time_ns for a, b in zip(msgs, msgs[1:], strict=False)]
    assert max(steps) > 3500e9 and min(steps) < -3500e9
    assert after["skipped_cycles"] - before["skipped_cycles"] <= 2  # the VM's own lateness
    assert all(m.record()["state"] == "running" for m in msgs)
    row(
        "wall clock +1 h (VM)",
        "date -s +1 hour, back",
        "- (monotonic loop)",
        "- (no fault)",
        "none (log times jump 1 h)",
        "-",
    )


def test_daemon_sigterm_stops_through_the_ramp_exit_0(bench) -> None:
    """Expected: SIGTERM: the stop ramp, then mode 0 as the last COMMAND the emulator is
    given; exit 0 and a complete log."""
    t0 = time.monotonic_ns()
    bench.daemon.send_signal(signal.SIGTERM)
    rc, out, err = finish(bench.daemon)
    bench.daemon = None
    assert rc == 0, err
    s = json.loads(out)
    assert s["log_complete"] and is_complete(s["log"])
    cmds = [command_of(a) for a in of(bench.actions(t0), "tap", "a2b", COMMAND)]
    stop_seq = cmds[0][0]
    assert cmds[-1][1] == 0 and cmds[-1][2] == 0
    cyc = [c for c in LogReader(s["log"]).records(CYCLE) if c["seq"] >= stop_seq]
    assert cyc[-1]["state"] == "stopped"  # the ramp (under one period at 200 ms), then mode 0
    zero = next(c for c in cmds if c[1] == 0 or c[2] == 0)[0]
    row("daemon SIGTERM", "SIGTERM", "at once (stop)", zero - stop_seq + 1, "none", 0)


# ---- one-shot daemons: cases that end the daemon ----------------------------------------


def one_shot(b: Bench, cfg: Path, cgroup: Path | None = None) -> tuple[WarmProcess, int]:
    """``hil run --arm`` until it is running (a COMMAND with enable on vcan0)."""
    watcher = Watcher(b.channels[0], COMMAND)
    t_start = time.monotonic_ns()  # the run's COMMANDs are noted from here
    argv = ("run", cfg, "--json", "-q", "--arm", "--duration", "600")
    proc = b.spawn("hil", *argv, cgroup=cgroup)
    b.one_shots.append(proc)
    try:
        watcher.wait(COMMAND, lambda v: int(v["enable"]) == 1)
    finally:
        watcher.close()
    progress(f"one-shot daemon {cfg.stem} running")
    time.sleep(1.0)
    return proc, t_start


def last_command_before(b: Bench, t0: int, t_ns: int) -> int:
    return [command_of(a) for a in of(b.actions(t0, t_ns), "tap", "a2b", COMMAND)][-1][0]


def rig_zeroed_after(b: Bench, t_ns: int, timeout_s: float = 30.0) -> int:
    """Monotonic ns of the emulator's own trip (its EMCY) after ``t_ns``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        emcy = of(b.actions(t_ns), "tap", "b2a", EMCY)
        if emcy:
            return emcy[0]["t_ns"]
        time.sleep(0.2)
    raise AssertionError("the emulator never tripped")


def children(pid: int) -> list[int]:
    return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


@pytest.mark.parametrize("how", ["SIGKILL", "OOM kill"])
def test_daemon_killed_the_rig_watchdog_zeroes_and_the_writer_finishes_the_log(bench, how) -> None:
    """Expected: no mode 0 from a killed daemon: the emulator's watchdog (40 T) trips and
    zeroes its input; the writer sees its parent gone and finishes a valid log (only the
    last cycles never handed to it are lost). An OOM kill is the kernel's SIGKILL: the
    daemon started inside a cgroup v2 group (all it allocates is charged there; a process
    moved in later keeps its charges where they were, so the last run's daemon, moved in
    with memory.max 8 MB, used almost nothing there and ran on), its writer moved out, then
    memory.max set to 0, below the group's use, whose anonymous pages cannot be reclaimed (no
    swap in the VM): the kernel's OOM killer kills it (memory.events oom_kill)."""
    cgroup = None if how == "SIGKILL" else oom_cgroup(how)
    cfg = bench.config(f"killed-{how.split()[0].lower()}")
    proc, t_run = one_shot(bench, cfg, cgroup)
    writer = children(proc.pid)
    t_kill = time.monotonic_ns()
    if cgroup is None:
        proc.kill()
    else:
        for w in writer:  # the daemon alone is the OOM killer's choice
            Path("/sys/fs/cgroup/cgroup.procs").write_text(str(w))
        use = int((cgroup / "memory.current").read_text())
        (cgroup / "memory.max").write_text("0")  # its anonymous pages cannot be reclaimed
    rc, out, _ = finish(proc, 120)
    assert rc == -signal.SIGKILL
    if cgroup is not None:
        events = dict(ln.split() for ln in (cgroup / "memory.events").read_text().splitlines())
        assert int(events["oom_kill"]) >= 1, events
    last_cmd = last_command_before(bench, t_run, time.monotonic_ns())
    t_trip = rig_zeroed_after(bench, t_kill)
    zero_cycles = round((t_trip - t_kill) / (PERIOD_S * 1e9))
    assert zero_cycles <= WATCHDOG_S / PERIOD_S + 10
    for w in writer:
        wait_gone(w)
    log = newest_log(bench.tmp / "logs", cfg.stem)
    complete = is_complete(log)
    if not complete:
        recover(log)
    seqs = [c["seq"] for c in LogReader(log).records(CYCLE)]
    lost = last_cmd - seqs[-1]
    assert 0 <= lost <= 1.0 / PERIOD_S
    row(
        f"daemon {how}",
        how if cgroup is None else f"memory.max 0 < its {use / 2**20:.1f} MiB",
        "the rig's watchdog",
        zero_cycles,
        f"{lost} cycles (log {'complete' if complete else 'recovered'})",
        "-9",
    )


def oom_cgroup(name: str) -> Path:
    """A cgroup v2 group with the memory controller (cgroup2 mounted if it is not), no limit
    yet: a process started in it and its memory.max set below its use is OOM-killed."""
    if not in_vm():
        pytest.skip("an OOM kill through a cgroup: inside the VM only")
    root = Path("/sys/fs/cgroup")
    if not (root / "cgroup.controllers").exists():
        subprocess.run(["mount", "-t", "cgroup2", "none", str(root)], check=False)
    if "memory" not in (root / "cgroup.controllers").read_text().split():
        pytest.skip("no cgroup v2 memory controller in this kernel")
    (root / "cgroup.subtree_control").write_text("+memory")
    cg = root / f"hil-faults-{name.split()[0].lower()}"
    cg.mkdir(exist_ok=True)
    (cg / "memory.max").write_text("max")
    return cg


def wait_gone(pid: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while Path(f"/proc/{pid}").exists() and time.monotonic() < end:
        time.sleep(0.1)


def newest_log(folder: Path, stem: str) -> Path:
    logs = sorted(folder.glob(f"*{stem}*.mcap"), key=lambda p: p.stat().st_mtime)
    logs = [p for p in logs if not p.name.endswith(".recovered.mcap")]
    assert logs, f"no log of {stem} in {folder}: {list(folder.iterdir())}"
    return logs[-1]


def test_writer_killed_the_daemon_faults_within_a_second_exit_1(bench) -> None:
    """Expected: the writer's liveness is checked once a second: FAULT (mode 0 at once),
    exit 1, the summary says the log is incomplete; the file recovers up to its last flush."""
    proc, t_run = one_shot(bench, bench.config("writer-killed"))
    (writer,) = children(proc.pid)
    t_kill = time.monotonic_ns()
    os.kill(writer, signal.SIGKILL)
    rc, out, err = finish(proc, 300)
    assert rc == 1, err
    s = json.loads(out)
    assert s["state"] == "fault" and "writer" in s["reason"] and not s["log_complete"], s
    cmds = [command_of(a) for a in of(bench.actions(t_run), "tap", "a2b", COMMAND)]
    at_kill = last_command_before(bench, t_run, t_kill)
    zero = next(c for c in cmds if c[0] > at_kill and (c[1] == 0 or c[2] == 0))[0]
    assert cycles_run(cmds, at_kill, zero) <= 1.0 / PERIOD_S + 2  # checked once a second
    recover(s["log"])
    seqs = [c["seq"] for c in LogReader(recovered_path(s["log"])).records(CYCLE)]
    # the writer runs behind the loop in a loaded VM: killed 1 s into the run, it may not have
    # flushed one cycle yet (seen at load 4): then every cycle of the run is lost
    assert is_complete(recovered_path(s["log"]))
    lost = cmds[-1][0] - (seqs[-1] if seqs else cmds[0][0] - 1)
    row(
        "log writer killed",
        "SIGKILL of the writer",
        cycles_run(cmds, at_kill, zero),
        cycles_run(cmds, at_kill, zero),
        f"{lost} cycles after its last flush",
        1,
    )


def cycles_run(cmds: list[tuple[int, int, int]], after: int, upto: int) -> int:
    """Cycles the daemon ran after COMMAND seq ``after`` up to ``upto`` (seq jumps over
    skipped deadlines are not cycles run), from the COMMANDs the emulator was given."""
    return len({c[0] for c in cmds if after < c[0] <= upto})


def fault_in_log(path: str | Path) -> tuple[int, str]:
    """(the seq of the last cycle before the first FAULT, the event's message), in file order."""
    seq = None
    for m in LogReader(Path(path)).messages([CYCLE, EVENTS]):
        rec = m.record()
        if m.topic == CYCLE:
            seq = rec["seq"]
        elif "-> fault" in rec["message"]:
            assert seq is not None, rec
            return seq, rec["message"]
    raise AssertionError(f"no FAULT event in {path}")


def mount_tmpfs(where: Path, size_mb: int, *opts: str) -> None:
    if not in_vm():
        pytest.skip("mounts a tmpfs: inside the VM only")
    where.mkdir(parents=True, exist_ok=True)
    o = ",".join((f"size={size_mb}m", *opts))
    subprocess.run(["mount", "-t", "tmpfs", "-o", o, "tmpfs", str(where)], check=True)


def test_disk_filling_the_daemon_faults_before_it_is_full_exit_1(bench) -> None:
    """Expected: free space is rechecked once a second: below 16 MB, FAULT (mode 0 at once)
    with an event naming the disk; the log is complete (the writer still had room); exit 1."""
    disk = bench.tmp / "small-disk"
    mount_tmpfs(disk, 40)
    try:
        (disk / "filler-1").write_bytes(b"\0" * (20 << 20))  # ~20 MB left
        cfg = bench.config("disk-full", logging={"dir": str(disk)})
        proc, t_run = one_shot(bench, cfg)
        t_fill = time.monotonic_ns()
        (disk / "filler-2").write_bytes(b"\0" * (6 << 20))  # ~14 MB left: below 16 MB
        rc, out, err = finish(proc, 300)
        assert rc == 1, err
        s = json.loads(out)
        assert s["state"] == "fault" and "disk" in s["reason"] and s["log_complete"], s
        at_fill = last_command_before(bench, t_run, t_fill)
        cmds = [command_of(a) for a in of(bench.actions(t_run), "tap", "a2b", COMMAND)]
        zero = next(c for c in cmds if c[0] >= at_fill and (c[1] == 0 or c[2] == 0))[0]
        fault_seq, why = fault_in_log(s["log"])
        assert "nearly full" in why, why
        # the FAULT came between cycles (the once-a-second check): a one-shot run ends there,
        # its stop sending mode 0 for the last SYNC (docs/daemon.md, "Stop"): that cycle's
        assert zero == fault_seq
        detected = cycles_run(cmds, at_fill, zero)
        assert detected <= 1.0 / PERIOD_S + 2
        row(
            "disk nearly full",
            "6 MB written by another, 14 MB left",
            detected,
            detected,
            "none (log complete)",
            1,
        )
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_read_only_log_folder_is_refused_before_anything_is_sent_exit_2(bench) -> None:
    """Expected: exit 2, a clear error naming logging.dir, no COMMAND on the bus."""
    ro = bench.tmp / "ro-disk"
    mount_tmpfs(ro, 4, "ro")
    try:
        cfg = bench.config("read-only", logging={"dir": str(ro)})
        t0 = time.monotonic_ns()
        proc = bench.spawn("hil", "run", cfg, "--json", "-q", "--arm")
        rc, out, err = finish(proc, 300)
        assert rc == 2, (out, err)
        assert "logging.dir" in err and "Traceback" not in err, err
        assert not of(bench.actions(t0), "tap", "a2b", COMMAND)
        row(
            "read-only log folder",
            "logging.dir on a read-only mount",
            "at start",
            "never enabled",
            "nothing (nothing ran)",
            2,
        )
    finally:
        subprocess.run(["umount", "-l", str(ro)], check=False)


def test_link_down_ends_the_run_exit_1_and_the_rig_watchdog_zeroes(bench) -> None:
    """Expected: `ip link set vcan0 down`: the daemon's bus is lost: it ends (error, exit 1)
    with its log complete; nothing reaches the rig, whose watchdog zeroes its input; after
    `up` the path works again (the rig's HEARTBEAT reaches vcan0)."""
    proc, t_run = one_shot(bench, bench.config("link-down"))
    t_down = time.monotonic_ns()
    subprocess.run(["ip", "link", "set", bench.channels[0], "down"], check=True)
    try:
        rc, out, err = finish(proc, 300)
        t_trip = rig_zeroed_after(bench, t_down)
    finally:
        subprocess.run(["ip", "link", "set", bench.channels[0], "up"], check=True)
    assert rc == 1, err
    s = json.loads(out)
    assert s["state"] == "error" and s["log_complete"], s
    watcher = Watcher(bench.channels[0], HEARTBEAT)
    try:
        watcher.wait(HEARTBEAT, timeout=30)
    finally:
        watcher.close()
    zero = round((t_trip - t_down) / (PERIOD_S * 1e9))
    row(
        "ip link set vcan0 down, up",
        "link down",
        "at the next send (bus lost)",
        f"{zero} (the rig's watchdog)",
        "none (log complete)",
        1,
    )
