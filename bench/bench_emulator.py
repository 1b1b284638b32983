"""Emulator speed: SYNC -> ENCODER round trip, and emulator CPU per simulated second at 1 kHz.

On python-can's virtual bus (any machine): the emulator's real serve loop in a thread of this
process, the master in the main thread (so the figures include thread hand-over under the
GIL). Baseline: a thread that echoes every frame, the virtual bus's own floor.

On vcan0 (natively, or in the project's VM: run with HIL_IN_VM=1 there, and the figures say
so): `hil emulate` as its own process, the master here; baseline: one frame from a second
socket of this process to the first, the kernel's floor. CPU per simulated second comes from
the emulator's own exit counters (process CPU time over its serve loop).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import replace
from pathlib import Path

import can
import yaml

from bench.harness import Comparison, compare, compare_runs, report, vcan_kind
from drivers.bus import RigBus
from drivers.protocol import DAEMON_RX, RIG_RX, FrameDecoder, Protocol
from hil.config import load_config
from plant_emulator.emulator import Emulator, EmulatorSettings, serve
from plant_emulator.models import make_plant

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "ma_hori_stable.yaml"
CFG = load_config(CONFIG)
PROTO = Protocol()
ENC_ID = PROTO.ids["ENCODER"]
SYNC_ID = PROTO.ids["SYNC"]


class _Thread:
    """Runs ``target(stop)`` in a thread and records that thread's CPU time."""

    def __init__(self, target):
        self.stop = threading.Event()
        self.cpu_s = 0.0
        self.wall_s = 0.0

        def body() -> None:
            c0, w0 = time.thread_time(), time.monotonic()
            target(self.stop)
            self.cpu_s, self.wall_s = time.thread_time() - c0, time.monotonic() - w0

        self.thread = threading.Thread(target=body, daemon=True)
        self.thread.start()

    def join(self) -> None:
        self.stop.set()
        self.thread.join(10)


def _served_emulator(channel: str, plant_clock: str) -> _Thread:
    settings = replace(
        EmulatorSettings.from_config(CFG, plant_clock=plant_clock),
        watchdog_s=1e6,
        sync_timeout_s=1e6,
    )
    emulator = Emulator(settings, make_plant(CFG.rig, CFG.encoder))
    bus = RigBus(can.Bus(interface="virtual", channel=channel), can_filters=PROTO.filters(RIG_RX))

    def run(stop: threading.Event) -> None:
        try:
            serve(bus, emulator, stop.is_set)
        finally:
            bus.shutdown()

    return _Thread(run)


def _echo(channel: str) -> _Thread:
    bus = can.Bus(interface="virtual", channel=channel)
    reply = PROTO.message(
        "ENCODER",
        {
            "count": 0,
            "rig_time_us": 0,
            "seq": 0,
            "enabled": 0,
            "watchdog_tripped": 0,
            "fault": 0,
            "drive_saturated": 0,
            "booted": 0,
            "sync_lost": 0,
        },
    )

    def run(stop: threading.Event) -> None:
        try:
            while not stop.is_set():
                msg = bus.recv(0.05)
                if msg is not None and msg.arbitration_id == SYNC_ID:
                    bus.send(reply)
        finally:
            bus.shutdown()

    return _Thread(run)


class _Master:
    def __init__(self, bus):
        self.bus = bus
        self.seq = 0
        self.syncs = [PROTO.message("SYNC", {"seq": s}) for s in range(1 << 16)]

    def round_trip(self) -> None:
        self.bus.send(self.syncs[self.seq])
        self.seq = (self.seq + 1) & 0xFFFF
        while True:
            msg = self.bus.recv(5.0)
            if msg is None:
                raise RuntimeError("no ENCODER within 5 s")
            if msg.arbitration_id == ENC_ID:
                return

    def cycles_at(self, rate_hz: float, duration_s: float) -> int:
        """SYNC, ENCODER, COMMAND at absolute deadlines (no catch-up); returns cycles done."""
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        end = t_next + duration_s
        n = 0
        while t_next < end:
            seq = self.seq
            self.round_trip()
            self.bus.send(
                PROTO.message(
                    "COMMAND",
                    {
                        "value": 0.5,
                        "seq": seq,
                        "mode": 1,
                        "enable": 1,
                        "fault_reset": 0,
                        "saturated": 0,
                    },
                )
            )
            n += 1
            t_next += period
            now = time.monotonic()
            if t_next > now:
                time.sleep(t_next - now)
            else:
                t_next = now
        return n


def bench_virtual() -> list[Comparison]:
    out = []
    emu_chan, echo_chan = f"b-{uuid.uuid4().hex}", f"e-{uuid.uuid4().hex}"
    emu = _served_emulator(emu_chan, "lockstep")
    echo = _echo(echo_chan)
    m_emu = _Master(can.Bus(interface="virtual", channel=emu_chan))
    m_echo = _Master(can.Bus(interface="virtual", channel=echo_chan))
    try:
        c = compare(
            "virtual: SYNC->ENCODER, emulator (lockstep)",
            m_emu.round_trip,
            "virtual: SYNC->reply, echo thread",
            m_echo.round_trip,
            calls_per_round=500,
            rounds=6,
            warmup=200,
        )
        c.extra["note"] = "one process: emulator serve loop in a thread, master in the main thread"
        out.append(c)
    finally:
        emu.join()
        echo.join()
        m_emu.bus.shutdown()
        m_echo.bus.shutdown()

    # CPU per simulated second, realtime plant, 1 kHz master
    figures: dict[str, list[float]] = {"emulator": [], "echo": []}
    rates: list[float] = []

    def run_emulator() -> None:
        chan = f"r-{uuid.uuid4().hex}"
        t = _served_emulator(chan, "realtime")
        m = _Master(can.Bus(interface="virtual", channel=chan))
        try:
            n = m.cycles_at(1000.0, 2.0)
        finally:
            t.join()
            m.bus.shutdown()
        figures["emulator"].append(t.cpu_s / t.wall_s)
        rates.append(n / 2.0)

    def run_echo() -> None:
        chan = f"q-{uuid.uuid4().hex}"
        t = _echo(chan)
        m = _Master(can.Bus(interface="virtual", channel=chan))
        try:
            m.cycles_at(1000.0, 2.0)
        finally:
            t.join()
            m.bus.shutdown()
        figures["echo"].append(t.cpu_s / t.wall_s)

    c = compare_runs(
        "virtual: 2 s realtime at 1 kHz, emulator",
        run_emulator,
        "virtual: 2 s at 1 kHz, echo thread",
        run_echo,
        rounds=2,
    )
    c.extra["emulator CPU s per simulated s"] = [round(x, 4) for x in figures["emulator"]]
    c.extra["echo thread CPU s per s"] = [round(x, 4) for x in figures["echo"]]
    c.extra["cycles per s achieved"] = rates
    out.append(c)
    return out


# ---- vcan0: the emulator as its own process ---------------------------------------------


def _spawn_emulator(tmp: Path, *args: str) -> tuple[subprocess.Popen, Path]:
    data = yaml.safe_load(CONFIG.read_text())
    data["bus"] = {"interface": "socketcan", "channel": "vcan0"}
    data["rig"].update({"watchdog_s": 1e3, "sync_timeout_s": 1e3})
    cfg = tmp / f"bench-{uuid.uuid4().hex[:6]}.yaml"
    cfg.write_text(yaml.safe_dump(data))
    stats = cfg.with_suffix(".json")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "plant_emulator",
            str(cfg),
            "--no-state-log",
            "-q",
            "--boot-file",
            str(tmp / "boot"),
            "--stats-json",
            str(stats),
            *args,
        ],
        cwd=ROOT,
    )
    return proc, stats


def _wait_boot(bus: RigBus, timeout_s: float = 600.0) -> None:
    """Until a HEARTBEAT with state boot_up: the new process is up (not a previous one's)."""
    dec = FrameDecoder(PROTO, DAEMON_RX)
    boot_up = PROTO.choices("HEARTBEAT", "state")["boot_up"]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = bus.recv(1.0)
        got = dec.decode(msg) if msg is not None else None
        if got and got[0] == "HEARTBEAT" and got[1]["state"] == boot_up:
            return
    raise RuntimeError("the emulator never sent its boot-up HEARTBEAT")


def _stop(proc: subprocess.Popen, stats: Path) -> dict:
    proc.send_signal(signal.SIGTERM)
    proc.wait(120)
    return json.loads(stats.read_text()) if stats.exists() else {}


def bench_vcan(realtime_rounds: int = 2) -> list[Comparison]:
    where = "in the qemu VM (software emulation)" if vcan_kind() == "vm" else "native vcan"
    out = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-emu-"))
    master_bus = RigBus(
        can.Bus(interface="socketcan", channel="vcan0"),
        can_filters=PROTO.filters(DAEMON_RX),
        receive_buffer_bytes=8 << 20,
    )
    proc, stats = _spawn_emulator(tmp, "--lockstep")
    try:
        _wait_boot(master_bus)
        master = _Master(master_bus)
        a = can.Bus(interface="socketcan", channel="vcan0")
        b = can.Bus(interface="socketcan", channel="vcan0", can_filters=PROTO.filters(["SYNC"]))
        sync = PROTO.message("SYNC", {"seq": 0})

        def kernel_floor() -> None:
            a.send(sync)
            b.recv(5.0)

        c = compare(
            f"vcan: SYNC->ENCODER, `hil emulate` process ({where})",
            master.round_trip,
            "vcan: one frame socket to socket, same process",
            kernel_floor,
            calls_per_round=300,
            rounds=4,
            warmup=100,
        )
        out.append(c)
        a.shutdown()
        b.shutdown()
    finally:
        _stop(proc, stats)

    cpu: list[float] = []
    rates: list[float] = []

    def run_realtime() -> None:
        p, s = _spawn_emulator(tmp, "--realtime")
        try:
            _wait_boot(master_bus)
            rates.append(_Master(master_bus).cycles_at(1000.0, 5.0) / 5.0)
        finally:
            st = _stop(p, s)
        if st:
            cpu.append(st["serve_cpu_s"] / st["serve_wall_s"])

    def idle() -> None:
        time.sleep(0.001)

    try:
        c = compare_runs(
            f"vcan: `hil emulate --realtime`, 5 s at 1 kHz ({where})",
            run_realtime,
            "sleep 1 ms (placeholder)",
            idle,
            rounds=realtime_rounds,
        )
    except Exception as exc:  # keep the round-trip figures
        print(f"realtime CPU run failed: {type(exc).__name__}: {exc}", flush=True)
        master_bus.shutdown()
        return out
    c.extra["emulator CPU s per simulated s (serve loop, incl. idle before start)"] = [
        round(x, 4) for x in cpu
    ]
    c.extra["cycles per s achieved by the master"] = rates
    c.extra["note"] = "the run time includes the emulator's start-up; read the CPU figure"
    out.append(c)
    master_bus.shutdown()
    return out


def main() -> None:
    kind = vcan_kind()
    if kind == "vm":  # the VM is ~6x slower: only what needs vcan, one realtime run
        report("emulator_vcan_vm", bench_vcan(realtime_rounds=1))
        return
    comparisons = bench_virtual()
    if kind == "native":
        comparisons += bench_vcan()
    report("emulator" if kind == "none" else "emulator_vcan", comparisons)


if __name__ == "__main__":
    os.chdir(ROOT)
    main()
