"""The daemon's control cycle (DESIGN.md "One control cycle"), owned by one class that owns time.

Per cycle n (deadline index; SYNC carries n mod 2^16)::

    wake at t0 + n*T  ->  SYNC(n)  ->  wait ENCODER(n)  ->  unwrap, speed  ->  controller
    ->  COMMAND(n)  ->  cycle record to the sink (non-blocking)

:class:`ControlLoop` takes a clock (:class:`~hil.timing.MonotonicClock` for ``hil run``,
:class:`~hil.timing.SimulatedClock` for lockstep) and a bus with ``send(msg)`` and
``recv(timeout)`` (a :class:`~drivers.bus.RigBus`, or the in-process rig of ``hil sim``).

Rules, as DESIGN.md fixes them:

- ENCODER(n) is awaited for ``timing.encoder_timeout_s`` after SYNC(n) (realtime); in
  lockstep without a plant-time bound, but a wall-clock wait beyond
  ``timing.lockstep_abort_s`` is a fault. A missing or late ENCODER repeats the last
  measurement, marks the cycle (``encoder_missing``) and a command is still sent; a late
  ENCODER of an earlier cycle is counted (``stale_encoder``) and dropped. More than
  ``timing.max_missed_cycles`` in a row: mode 0 and FAULT.
- An overrun skips the deadlines already passed (no catch-up burst); SYNC's seq jumps, the
  skipped cycles are counted and logged (``skipped_cycles``), and the controller is stepped
  once per skipped deadline with the held measurement so its operators keep a uniform grid.
  Skipped deadlines count as missing measurements toward the FAULT limit.
- The rig's ``drive_saturated`` status bit is fed to the controller (anti-windup).
- Start-up handshake with the rig (plant_emulator/emulator.py semantics): a latched rig
  fault is cleared by a fault-reset *edge*, COMMAND with ``fault_reset`` 0 then 1 (both for
  the current SYNC), before the drive is enabled; a rig fault while running is a FAULT.
- ANY stop (end of duration, SIGINT/SIGTERM through ``should_stop``, FAULT, an exception)
  sends a mode-0 COMMAND for the last SYNC as the last COMMAND; the caller closes the log.
"""

from __future__ import annotations

import math
import time
from array import array
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from drivers.encoder import CountUnwrapper, SpeedEstimator
from drivers.protocol import (
    COMMAND,
    DAEMON_HEARTBEAT,
    DAEMON_RX,
    EMCY,
    ENCODER,
    HEARTBEAT,
    SYNC,
    FrameDecoder,
    Protocol,
)
from hil.can_mcap import frame_record
from hil.controllers import build_controller
from hil.mcapio import schemas
from hil.mcapio.sink import NullSink, Sink
from hil.metrics import step_metrics
from hil.schema import ConfigError
from hil.timing import JitterStats

SEQ_MODULUS = 1 << 16
HEARTBEAT_PERIOD_S = 0.1
#: reset edges tried before a rig fault that does not clear is a FAULT
RESET_ATTEMPTS = 3
COMMAND_MODES = {"torque": "torque_nm", "voltage": "voltage"}
STATUS_BITS = ("enabled", "watchdog_tripped", "fault", "drive_saturated", "booted", "sync_lost")
CYCLE, CAN_RX, CAN_TX, EVENTS, STATS = (
    "/hil/cycle",
    "/can/rx",
    "/can/tx",
    "/hil/events",
    "/hil/stats",
)


# ---- bus load -----------------------------------------------------------------------------


def frame_bits(dlc: int, *, worst_case_stuffing: bool) -> int:
    """Bits on the wire of one classic standard-id data frame, interframe space included.

    44 bits of frame (SOF, 11-bit id, RTR, IDE, r0, DLC, CRC, delimiters, ACK, EOF) + 8*dlc
    + 3 interframe bits; bit stuffing adds at most one bit per 4 of the 34 + 8*dlc stuffed
    bits (SOF to CRC).
    """
    bits = 47 + 8 * dlc
    if worst_case_stuffing:
        bits += (34 + 8 * dlc - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """The plan's share of the bus: SYNC + ENCODER + COMMAND per cycle, heartbeats both ways."""

    frames_per_cycle: int
    bits_per_cycle: int
    bits_per_cycle_worst: int
    load: float  # without stuffing
    load_worst: float  # worst-case bit stuffing
    bitrate: int
    period_s: float

    def describe(self) -> str:
        return (
            f"{self.frames_per_cycle} frames per {self.period_s * 1e3:g} ms cycle at "
            f"{self.bitrate} bit/s: bus load {self.load * 100:.1f} % "
            f"({self.load_worst * 100:.1f} % with worst-case bit stuffing)"
        )


def bus_load(protocol: Protocol, period_s: float, bitrate: int) -> BusLoad:
    """The bus load of one node's cycle at ``bitrate``."""
    dlc = {name: c.length for name, c in protocol.codecs.items()}
    cycle = (SYNC, ENCODER, COMMAND)
    hb = (DAEMON_HEARTBEAT, HEARTBEAT)
    per_hb = period_s / HEARTBEAT_PERIOD_S

    def bits(worst: bool) -> float:
        b = sum(frame_bits(dlc[m], worst_case_stuffing=worst) for m in cycle)
        return b + per_hb * sum(frame_bits(dlc[m], worst_case_stuffing=worst) for m in hb)

    nominal, worst = bits(False), bits(True)
    wire = bitrate * period_s
    return BusLoad(
        len(cycle), round(nominal), round(worst), nominal / wire, worst / wire, bitrate, period_s
    )


def check_bus_load(load: BusLoad, max_bus_load: float) -> None:
    """Refuse (ConfigError, exit 2) a plan above ``bus.max_bus_load`` (worst-case stuffing)."""
    if load.load_worst > max_bus_load:
        raise ConfigError(
            "bus.max_bus_load",
            max_bus_load,
            f"is below the plan's load: {load.describe()}; lengthen timing.period_s, "
            "raise the bitrate or bus.max_bus_load",
        )


# ---- setpoint --------------------------------------------------------------------------


class SetpointProfile:
    """Piecewise-constant steps, optionally slew-limited; ``offset_pct`` added on top."""

    def __init__(self, sp, period_s: float):
        self.steps = [(float(t), float(v)) for t, v in sp.steps]
        self.factor = 1.0 + sp.offset_pct / 100.0
        self.max_step = None if sp.ramp_rate_per_s is None else sp.ramp_rate_per_s * period_s
        self._i = 0
        self._value: float | None = None

    def target(self, t_s: float) -> float:
        steps = self.steps
        while self._i + 1 < len(steps) and steps[self._i + 1][0] <= t_s + 1e-12:
            self._i += 1
        return steps[self._i][1]

    def step(self, t_s: float) -> tuple[float, float]:
        """(reference, setpoint given to the controller) at ``t_s``; call once per cycle."""
        target = self.target(t_s)
        v = self._value
        if self.max_step is None or v is None:
            v = target if self.max_step is None else 0.0
        if self.max_step is not None:
            v = min(max(target, v - self.max_step), v + self.max_step)
        self._value = v
        return v, v * self.factor


# ---- the result ---------------------------------------------------------------------------


@dataclass
class LoopResult:
    """How a run ended and what it counted; the per-cycle traces feed the step metrics."""

    state: str = "starting"  # finished, stopped, fault, error
    reason: str = ""
    cycles: int = 0  # cycles run (COMMANDs sent for a SYNC)
    last_seq: int = -1
    encoder_missing: int = 0
    skipped_cycles: int = 0
    overruns: int = 0
    stale_encoder: int = 0
    saturated_cycles: int = 0
    running_cycles: int = 0
    malformed: dict[str, int] = field(default_factory=dict)
    bus: dict[str, int] = field(default_factory=dict)
    events: list[tuple[str, str]] = field(default_factory=list)
    rig_boot_counter: int | None = None
    jitter: dict = field(default_factory=dict)
    wall_s: float = 0.0
    simulated_s: float = 0.0
    bus_load: BusLoad | None = None
    t_s: array = field(default_factory=lambda: array("d"))
    reference: array = field(default_factory=lambda: array("d"))
    speed: array = field(default_factory=lambda: array("d"))
    saturated: array = field(default_factory=lambda: array("b"))
    cycle_us: array = field(default_factory=lambda: array("d"))  # wake-to-COMMAND per cycle
    lateness_us: array = field(default_factory=lambda: array("d"))  # wake - deadline

    @property
    def saturation_share(self) -> float:
        """Share of running cycles whose command was limited (daemon limit or drive bit)."""
        return self.saturated_cycles / self.running_cycles if self.running_cycles else 0.0


def step_summaries(result: LoopResult, steps, speed=None) -> list[dict]:
    """hil.metrics step metrics per setpoint step, from the loop's traces (``speed`` overrides)."""
    import numpy as np

    t = np.frombuffer(result.t_s, dtype=np.float64)
    y = np.frombuffer(result.speed if speed is None else speed, dtype=np.float64)
    n = min(t.size, y.size)
    t, y = t[:n], y[:n]
    sat = np.frombuffer(result.saturated, dtype=np.int8)[:n].astype(bool)
    out = []
    for i, (t0, value) in enumerate(steps):
        t1 = steps[i + 1][0] if i + 1 < len(steps) else math.inf
        keep = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
        if keep.sum() < 3:
            continue
        m = step_metrics(t[keep], y[keep], float(value), t0=float(t0), saturated=sat[keep])
        out.append({"t0_s": float(t0), **m.as_dict()})
    return out


# ---- the loop ---------------------------------------------------------------------------


def _status_word(v: dict) -> int:
    return sum(int(v[b]) << i for i, b in enumerate(STATUS_BITS))


class ControlLoop:
    """The cycle of one run; :meth:`run` returns a :class:`LoopResult`. See the module doc."""

    def __init__(
        self,
        cfg,
        bus,
        clock,
        *,
        sink: Sink | None = None,
        duration_s: float | None = None,
        should_stop: Callable[[], bool] | None = None,
        on_progress: Callable[[int, int], object] | None = None,
        protocol: Protocol | None = None,
        bitrate: int | None = None,
        answers_synchronously: bool = False,
    ):
        self.cfg = cfg
        self.bus = bus
        self.clock = clock
        self.lockstep = bool(clock.lockstep)
        #: the bus's answers are already queued when send() returns (hil sim's in-process rig)
        self.synchronous = answers_synchronously
        self.sink = sink or NullSink()
        if self.lockstep and hasattr(self.sink, "put_wait"):  # no deadlines: lose nothing
            self._put = lambda topic, rec, t=None: self.sink.put_wait(topic, rec, t, 1.0)
        else:
            self._put = self.sink.put
        self.should_stop = should_stop or (lambda: False)
        self.on_progress = on_progress
        t = cfg.timing
        self.period_s = t.period_s
        self.period_ns = round(t.period_s * 1e9)
        self.duration_s = cfg.duration_s if duration_s is None else duration_s
        self.n_end = max(1, round(self.duration_s / t.period_s))
        self.proto = protocol or Protocol(cfg.bus.node_id, cfg.bus.id_base)
        self.load = bus_load(self.proto, t.period_s, bitrate or cfg.bus.bitrate)
        check_bus_load(self.load, cfg.bus.max_bus_load)
        self.decoder = FrameDecoder(self.proto, DAEMON_RX)
        self.ctrl = build_controller(cfg)
        self.unwrap = CountUnwrapper(cfg.encoder.counter_bits)
        self.speed_est = SpeedEstimator(cfg.encoder)
        self.setpoint = SetpointProfile(cfg.setpoint, t.period_s)
        modes = self.proto.choices(COMMAND, "mode")
        self.mode_own = modes[COMMAND_MODES[cfg.limits.command_mode]]
        self.mode_off = modes["off"]
        self._hb_states = self.proto.choices(DAEMON_HEARTBEAT, "state")
        self._emcy_codes = {v: k for k, v in self.proto.choices(EMCY, "code").items()}
        self._rig_states = {v: k for k, v in self.proto.choices(HEARTBEAT, "state").items()}
        self._ids = self.proto.ids
        self._enc_id = self._ids[ENCODER]
        self._sync_codec = self.proto.codecs[SYNC]
        self._cmd_codec = self.proto.codecs[COMMAND]
        self._log_frames = cfg.logging.frames
        self._stats_every = max(1, round(1.0 / t.period_s))
        self.jitter = JitterStats()
        self.result = LoopResult(bus_load=self.load)
        self.counters: Counter[str] = Counter()
        self.state = "starting"
        self._last_sync_seq: int | None = None
        self._last_cmd: tuple[int, int] | None = None  # (seq, mode) of the last COMMAND sent
        self._log_time: int | None = 0 if self.lockstep else None
        self._next_hb_ns = 0
        self._rig_boot: int | None = None

    # ---- logging helpers --------------------------------------------------------------

    def event(self, level: str, message: str) -> None:
        self.result.events.append((level, message))
        t = time.time_ns()
        rec = schemas.event(level, message, name="hil.loop", time_ns=t)
        self._put(EVENTS, rec, self._log_time if self.lockstep else t)

    def _send(self, msg: can.Message) -> bool:
        ok = self.bus.send(msg)
        if self._log_frames:
            msg.timestamp = msg.timestamp or time.time()
            self._put(CAN_TX, frame_record(msg, "tx"), self._log_time)
        return ok

    def _sync(self, seq16: int) -> None:
        data = self._sync_codec.encode({"seq": seq16})
        self._send(
            can.Message(arbitration_id=self._ids[SYNC], is_extended_id=False, dlc=2, data=data)
        )
        self._last_sync_seq = seq16

    def _command(self, seq16: int, value: float, mode: int, enable: int, reset: int, sat: int):
        data = self._cmd_codec.encode(
            {
                "value": value,
                "seq": seq16,
                "mode": mode,
                "enable": enable,
                "fault_reset": reset,
                "saturated": sat,
            }
        )
        self._send(
            can.Message(arbitration_id=self._ids[COMMAND], is_extended_id=False, dlc=8, data=data)
        )
        self._last_cmd = (seq16, mode)

    def _heartbeat(self, now_ns: int, *, force_state: str | None = None) -> None:
        if force_state is None and now_ns < self._next_hb_ns:
            return
        self._next_hb_ns = max(self._next_hb_ns + round(HEARTBEAT_PERIOD_S * 1e9), now_ns)
        state = force_state or {
            "running": "enabled",
            "fault": "fault",
            "starting": "boot_up",
        }.get(self.state, "ready")
        self._send(
            self.proto.message(
                DAEMON_HEARTBEAT, {"state": self._hb_states[state], "boot_counter": 0}
            )
        )

    def _set_state(self, state: str, why: str = "") -> None:
        if state != self.state:
            level = "error" if state == "fault" else "info"
            self.event(level, f"state {self.state} -> {state}" + (f": {why}" if why else ""))
            self.state = state

    # ---- receiving --------------------------------------------------------------------

    def _on_other(self, name: str, v: dict) -> None:
        if name == HEARTBEAT:
            boot = int(v["boot_counter"])
            state = self._rig_states.get(int(v["state"]), str(v["state"]))
            if self._rig_boot is None:
                self.event("info", f"rig heartbeat: state {state}, boot counter {boot}")
            elif boot != self._rig_boot or state == "boot_up":
                self.event("warning", f"rig rebooted (boot counter {self._rig_boot} -> {boot})")
            self._rig_boot = boot
            self.result.rig_boot_counter = boot
        elif name == EMCY:
            code = self._emcy_codes.get(int(v["code"]), f"{int(v['code']):#06x}")
            self.counters[f"emcy_{code}"] += 1
            self.event("info" if code == "no_error" else "warning", f"rig EMCY {code}")

    def _wait_encoder(self, seq16: int, sent_ns: int) -> dict | None:
        """ENCODER(seq) or None (missing/late). Raises _Abort in lockstep past the abort time."""
        target = seq16 & 0xFF
        decode = self.decoder.decode
        if self.synchronous:
            deadline_wall = None
        elif self.lockstep:
            deadline_wall = time.monotonic() + self.cfg.timing.lockstep_abort_s
        else:
            deadline_wall = (sent_ns + round(self.cfg.timing.encoder_timeout_s * 1e9)) * 1e-9
        while True:
            if deadline_wall is None:
                timeout = 0.0
            else:
                now = time.monotonic() if self.lockstep else self.clock.now_ns() * 1e-9
                timeout = max(0.0, deadline_wall - now)
            msg = self.bus.recv(timeout)
            if msg is None:
                if self.lockstep and not self.synchronous:
                    raise _Abort(
                        f"lockstep: no ENCODER({seq16}) within timing.lockstep_abort_s = "
                        f"{self.cfg.timing.lockstep_abort_s:g} s of wall-clock time"
                    )
                return None
            if self._log_frames:
                self._put(CAN_RX, frame_record(msg, "rx"), self._log_time)
            got = decode(msg)
            if got is None:
                continue
            name, v = got
            if name == ENCODER:
                if int(v["seq"]) == target:
                    return v
                self.result.stale_encoder += 1
                continue
            self._on_other(name, v)

    def _drain(self) -> None:
        """Frames that came between cycles (late ENCODERs, HEARTBEAT, EMCY): handle, don't wait."""
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            if self._log_frames:
                self._put(CAN_RX, frame_record(msg, "rx"), self._log_time)
            got = self.decoder.decode(msg)
            if got is None:
                continue
            if got[0] == ENCODER:
                self.result.stale_encoder += 1
            else:
                self._on_other(*got)

    # ---- the run ----------------------------------------------------------------------

    def run(self) -> LoopResult:
        res = self.result
        wall0 = time.perf_counter()
        self.event("info", f"start: {self.load.describe()}")
        try:
            self._cycles()
        except _Abort as exc:
            self._fault(str(exc))
        except KeyboardInterrupt:
            res.state, res.reason = "stopped", "KeyboardInterrupt"
        except BaseException as exc:
            res.state, res.reason = "error", f"{type(exc).__name__}: {exc}"
            self._safe_stop()
            raise
        finally:
            self._safe_stop()
            res.wall_s = time.perf_counter() - wall0
            res.jitter = self.jitter.summary()
            res.cycle_us = self.jitter.cycle_us
            res.lateness_us = self.jitter.lateness_us
            res.overruns = self.jitter.overruns
            res.skipped_cycles = self.jitter.skipped
            res.malformed = dict(self.decoder.malformed)
            res.bus = dict(getattr(self.bus, "stats", {}) or {})
            self._stats_record(final=True)
            self.event(
                "error" if res.state in ("fault", "error") else "info",
                f"stop ({res.state}{': ' + res.reason if res.reason else ''}) after "
                f"{res.cycles} cycles",
            )
        return res

    def _fault(self, why: str) -> None:
        self._set_state("fault", why)
        self.result.state, self.result.reason = "fault", why

    def _safe_stop(self) -> None:
        """Mode 0 for the last SYNC (unless already the last COMMAND) and a last heartbeat."""
        if getattr(self, "_stopped", False):
            return
        self._stopped = True
        seq = self._last_sync_seq if self._last_sync_seq is not None else 0
        try:
            if self._last_cmd != (seq, self.mode_off):
                self._command(seq, 0.0, self.mode_off, 0, 0, 0)
            self._heartbeat(0, force_state="fault" if self.state == "fault" else "stopped")
        except Exception as exc:  # the bus is gone: nothing more can be sent
            self.result.events.append(("error", f"stop command not sent: {exc}"))

    def _stats_record(self, final: bool = False) -> None:
        r = self.result
        rec = {
            "cycles": r.cycles,
            **self.jitter.window(),
            "overruns": self.jitter.overruns,
            "skipped_cycles": self.jitter.skipped,
            "encoder_missing": r.encoder_missing,
            "stale_encoder": r.stale_encoder,
            "malformed": self.decoder.malformed_total,
            "log_dropped": int(self.sink.dropped),
            "bus_load": self.load.load_worst,
            "final": final,
        }
        self._put(STATS, rec, self._log_time)

    def _cycles(self) -> None:  # noqa: C901 - one cycle, read top to bottom
        cfg = self.cfg
        res = self.result
        clock = self.clock
        ctrl = self.ctrl
        put = self._put
        lockstep = self.lockstep
        period_ns = self.period_ns
        period_s = self.period_s
        max_missed = cfg.timing.max_missed_cycles
        rad_per_count = cfg.encoder.motor_rad_per_count
        lo, hi = cfg.limits.lower, cfg.limits.output_max
        perf = time.perf_counter_ns
        stats_every = self._stats_every
        t0 = clock.now_ns()
        if not lockstep:
            t0 += period_ns  # the first deadline: one period from now
        self._next_hb_ns = t0
        n = 0
        missed_row = 0
        last_enc_n: int | None = None
        raw = count = rig_time = 0
        status = 0
        speed = 0.0
        drive_sat = False
        reset_phase = 0
        reset_tries = 0
        n_end = self.n_end
        progress = self.on_progress
        while n < n_end:
            if self.should_stop():
                res.state, res.reason = "stopped", "signal"
                return
            skipped_now = 0
            if not lockstep:  # past the next deadline already: skip to the latest passed one
                behind = (clock.now_ns() - t0) // period_ns
                if behind > n:
                    skipped_now = min(behind, n_end) - n
                    self.jitter.overruns += 1
                    self.jitter.skipped += skipped_now
                    self.event("warning", f"overrun: {skipped_now} deadline(s) skipped at seq {n}")
                    n += skipped_now
                    if n >= n_end:
                        break
            deadline = t0 + n * period_ns
            self._log_time = deadline if lockstep else None
            wake = clock.sleep_until(deadline)
            c0 = perf()
            seq16 = n % SEQ_MODULUS
            self._drain()
            self._sync(seq16)
            t_sync = clock.now_ns()
            enc = self._wait_encoder(seq16, t_sync)
            t_enc = clock.now_ns() if enc is not None else None
            t_s = n * period_s
            if enc is not None:
                raw = int(enc["count"])
                rig_time = int(enc["rig_time_us"])
                count = self.unwrap.update(raw)
                dn = 1 if last_enc_n is None else n - last_enc_n
                speed = self.speed_est.update(count, rig_time, dn * period_s)
                status = _status_word(enc)
                drive_sat = bool(enc["drive_saturated"])
                rig_fault = bool(enc["fault"])
                last_enc_n = n
            # deadlines without a measurement in a row: skipped ones and missing ENCODERs
            missed_row += skipped_now
            if enc is not None:
                gap, missed_row = missed_row, 0
            else:
                res.encoder_missing += 1
                missed_row += 1
                gap = missed_row
                rig_fault = False
                if missed_row == 1:
                    self.event("warning", f"ENCODER({seq16}) missing: last measurement repeated")
            # ---- state machine: what this cycle's COMMAND is
            value, mode, enable, reset, sat = 0.0, self.mode_off, 0, 0, 0
            u_raw = 0.0
            integ = 0.0
            rate_limited = False
            reference, sp = self.setpoint.step(t_s)
            compute_us = 0.0
            if gap > max_missed:
                self._fault(
                    f"{gap} cycles in a row without ENCODER "
                    f"(timing.max_missed_cycles = {max_missed})"
                )
            elif self.state == "starting":
                if enc is None:
                    pass  # nothing known about the rig yet: mode 0
                elif rig_fault:
                    self._set_state("resetting", "rig reports a latched fault")
                    reset_phase, reset_tries = 0, 0
                else:
                    self._set_state("running", "rig ready")
            elif self.state == "resetting" and enc is not None and not rig_fault:
                self._set_state("running", "rig fault cleared")
            elif self.state == "running" and rig_fault:
                why = [b for b in ("watchdog_tripped", "sync_lost") if enc[b]]
                self._fault(f"rig fault while running ({', '.join(why) or 'fault bit'})")
            if self.state == "resetting":
                reset = reset_phase & 1
                reset_phase += 1
                if reset:
                    reset_tries += 1
                if reset_tries > RESET_ATTEMPTS and reset == 0:
                    self._fault(f"rig fault does not clear after {RESET_ATTEMPTS} reset edges")
            if self.state == "running":
                k0 = perf()
                for _ in range(skipped_now):  # keep the operators' grid uniform
                    ctrl.step(sp, speed, drive_saturated=drive_sat)
                out = ctrl.step(sp, speed, drive_saturated=drive_sat)
                compute_us = (perf() - k0) * 1e-3
                value, mode, enable = out.u, self.mode_own, 1
                u_raw = out.u_unlimited
                integ = out.integral
                sat = 1 if out.saturated else 0
                clamped = hi if u_raw > hi else (lo if u_raw < lo else u_raw)
                rate_limited = value != clamped
                res.running_cycles += 1
                res.saturated_cycles += sat
            self._command(seq16, value, mode, enable, reset, sat)
            t_cmd = clock.now_ns()
            c1 = perf()
            self._heartbeat(t_cmd)
            cycle_us = (c1 - c0) * 1e-3
            lateness_us = (wake - deadline) * 1e-3
            self.jitter.add(lateness_us, cycle_us)
            res.cycles += 1
            res.last_seq = n
            res.t_s.append(t_s)
            res.reference.append(reference)
            res.speed.append(speed)
            res.saturated.append(sat)
            put(
                CYCLE,
                {
                    "seq": n,
                    "t_deadline_ns": deadline,
                    "t_wake_ns": wake,
                    "t_sync_ns": t_sync,
                    "t_encoder_ns": t_enc,
                    "t_command_ns": t_cmd,
                    "plant_time_s": t_s,
                    "count": raw,
                    "count_unwrapped": count,
                    "rig_time_us": rig_time,
                    "encoder_status": status,
                    "position_rad": count * rad_per_count,
                    "speed_rad_s": speed,
                    "reference_rad_s": reference,
                    "setpoint_rad_s": sp,
                    "error_rad_s": sp - speed,
                    "command_raw": u_raw,
                    "command_applied": value,
                    "command_mode": mode,
                    "saturated": bool(sat),
                    "drive_saturated": drive_sat,
                    "rate_limited": rate_limited,
                    "anti_windup_active": bool(sat),
                    "integrator_state": integ,
                    "compute_us": compute_us,
                    "lateness_us": lateness_us,
                    "cycle_us": cycle_us,
                    "encoder_missing": enc is None,
                    "missed_in_a_row": missed_row,
                    "skipped_cycles": skipped_now,
                    "flags": enable | (reset << 1) | (sat << 2),
                    "state": self.state,
                },
                self._log_time,
            )
            if res.cycles % stats_every == 0:
                self._stats_record()
                if progress is not None:
                    progress(n + 1, n_end)
            if self.state == "fault":
                return
            n += 1
        res.state, res.reason = "finished", ""


class _Abort(Exception):
    """Lockstep wall-clock abort: the rig did not answer at all."""


def describe_result(res: LoopResult) -> dict[str, Any]:
    """The JSON-able part of a result (no traces)."""
    return {
        "state": res.state,
        "reason": res.reason,
        "cycles": res.cycles,
        "last_seq": res.last_seq,
        "encoder_missing": res.encoder_missing,
        "stale_encoder": res.stale_encoder,
        "skipped_cycles": res.skipped_cycles,
        "overruns": res.overruns,
        "saturation_share": res.saturation_share,
        "malformed": res.malformed,
        "bus": res.bus,
        "rig_boot_counter": res.rig_boot_counter,
        "timing": res.jitter,
        "wall_s": res.wall_s,
        "bus_load": None
        if res.bus_load is None
        else {"nominal": res.bus_load.load, "worst_case": res.bus_load.load_worst},
    }
