"""The rig as a CiA 402 drive: cyclic synchronous torque over CANopen, the same plant behind it.

:class:`Cia402Drive` has the face of :class:`~plant_emulator.emulator.Emulator` (sans-I/O
``start``/``handle``/``poll``/``next_due``/``stop``), so :func:`~plant_emulator.emulator.serve`
runs it as the ``hil emulate`` process and a test can drive it directly.

- Object dictionary: ``plant_emulator/cia402.eds`` (the standard's object list, no vendor's),
  a canopen ``LocalNode`` whose SDO server answers the master's SDO requests; its own
  network stand-in collects the answers (no canopen thread, no bus of canopen's).
- NMT (pre-operational, operational, stopped, reset), the boot-up message and the heartbeat
  producer (0x1017, ms) are this module's; PDOs are processed only when operational.
- The device control state machine is written here from the standard's tables (CiA 402-2,
  "device control": the states, the controlword commands and transitions 0-16, the
  statusword bits), NOT from canopen's ``BaseNode402`` that the daemon's side leans on, so
  the two sides do not share one misunderstanding.
- Cyclic synchronous torque (0x6060 = 10): the RPDO (mapped by the master: controlword
  0x6040, target torque 0x6071 in per mille of the rated torque 0x6076) is taken at each
  SYNC; the TPDO (statusword 0x6041, position actual 0x6064, torque actual 0x6077) answers
  each SYNC with the position sampled there. Plant clocks as the hilrig emulator's: lockstep
  (SYNC counter ticks x T, a command acting at t_n + d) or realtime.
- Faults: no SYNC for ``sync_timeout_s`` or no RPDO for ``watchdog_s`` while operation is
  enabled, or :meth:`Cia402Drive.inject_fault`: fault reaction (torque to zero) -> fault,
  EMCY with the code; only a fault-reset edge (controlword bit 7, 0 -> 1) leaves it.
- Polarity 0x607E bit 7 reverses the direction of motion as a whole: the torque applied and
  the position reported are both negated.
"""

from __future__ import annotations

import struct
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

import can

from plant_emulator.emulator import advance_plant

EDS_PATH = Path(str(files("plant_emulator") / "cia402.eds"))

# ---- the device control state machine (CiA 402-2, device control) ------------------------

NOT_READY = "not ready to switch on"
SWITCH_ON_DISABLED = "switch on disabled"
READY_TO_SWITCH_ON = "ready to switch on"
SWITCHED_ON = "switched on"
OPERATION_ENABLED = "operation enabled"
QUICK_STOP_ACTIVE = "quick stop active"
FAULT_REACTION_ACTIVE = "fault reaction active"
FAULT = "fault"

#: statusword bits 0-6 of each state (bit 0 ready to switch on, 1 switched on, 2 operation
#: enabled, 3 fault, 4 voltage enabled, 5 quick stop (0 = active), 6 switch on disabled)
STATUSWORD_BITS = {
    NOT_READY: 0x00,
    SWITCH_ON_DISABLED: 0x40,
    READY_TO_SWITCH_ON: 0x21,
    SWITCHED_ON: 0x33,
    OPERATION_ENABLED: 0x37,
    QUICK_STOP_ACTIVE: 0x17,
    FAULT_REACTION_ACTIVE: 0x1F,
    FAULT: 0x08,
}
SW_REMOTE = 1 << 9
SW_INTERNAL_LIMIT = 1 << 11
SW_TARGET_TORQUE_USED = 1 << 12  # cyclic synchronous torque: the target torque is applied
CW_FAULT_RESET = 1 << 7
#: quick stop option codes 0x605A after which quick stop active ends in switch on disabled
#: by itself (5-8 stay in quick stop active)
QUICK_STOP_TO_DISABLED = frozenset({0, 1, 2, 3, 4})
MODE_CST = 10


def device_command(controlword: int) -> str:
    """The controlword's device control command (bits 0-3 and 7; the standard's coding)."""
    if controlword & CW_FAULT_RESET:
        return "fault reset"
    if not controlword & 0x02:
        return "disable voltage"
    if not controlword & 0x04:
        return "quick stop"
    if not controlword & 0x01:
        return "shutdown"
    return "enable operation" if controlword & 0x08 else "switch on"


#: (state, command) -> next state: transitions 2-12 and 16 (15 is the fault-reset edge)
TRANSITIONS: dict[tuple[str, str], str] = {
    (SWITCH_ON_DISABLED, "shutdown"): READY_TO_SWITCH_ON,  # 2
    (READY_TO_SWITCH_ON, "switch on"): SWITCHED_ON,  # 3
    (READY_TO_SWITCH_ON, "enable operation"): OPERATION_ENABLED,  # 3 + 4
    (SWITCHED_ON, "enable operation"): OPERATION_ENABLED,  # 4
    (OPERATION_ENABLED, "switch on"): SWITCHED_ON,  # 5 (disable operation)
    (SWITCHED_ON, "shutdown"): READY_TO_SWITCH_ON,  # 6
    (READY_TO_SWITCH_ON, "disable voltage"): SWITCH_ON_DISABLED,  # 7
    (READY_TO_SWITCH_ON, "quick stop"): SWITCH_ON_DISABLED,  # 7
    (OPERATION_ENABLED, "shutdown"): READY_TO_SWITCH_ON,  # 8
    (OPERATION_ENABLED, "disable voltage"): SWITCH_ON_DISABLED,  # 9
    (SWITCHED_ON, "disable voltage"): SWITCH_ON_DISABLED,  # 10
    (SWITCHED_ON, "quick stop"): SWITCH_ON_DISABLED,  # 10
    (OPERATION_ENABLED, "quick stop"): QUICK_STOP_ACTIVE,  # 11
    (QUICK_STOP_ACTIVE, "disable voltage"): SWITCH_ON_DISABLED,  # 12
}


def next_state(state: str, controlword: int, last_controlword: int, quick_stop_code: int) -> str:
    """The state after ``controlword`` in ``state`` (the last one gives the reset edge)."""
    if state == FAULT:
        rising = controlword & CW_FAULT_RESET and not last_controlword & CW_FAULT_RESET
        return SWITCH_ON_DISABLED if rising else FAULT  # 15
    command = device_command(controlword)
    if state == QUICK_STOP_ACTIVE and command == "enable operation":
        return OPERATION_ENABLED if quick_stop_code not in QUICK_STOP_TO_DISABLED else state  # 16
    return TRANSITIONS.get((state, command), state)


# ---- EMCY codes (CiA 301) ----------------------------------------------------------------

EMCY_NO_ERROR = 0x0000
EMCY_COMMUNICATION = 0x8100  #: SYNC lost (no SYNC within sync_timeout_s)
EMCY_RPDO_TIMEOUT = 0x8250  #: no RPDO within watchdog_s
EMCY_DEVICE_HARDWARE = 0x5000  #: an injected drive fault (a test's)

NMT_BOOT, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
_NMT_COMMANDS = {0x01: NMT_OPERATIONAL, 0x02: NMT_STOPPED, 0x80: NMT_PRE_OPERATIONAL}
SYNC_ID = 0x080
_PDO_FORMATS = {8: "B", 16: "H", 32: "I"}
_SIGNED = {0x6071: "h", 0x6077: "h", 0x6064: "i", 0x6060: "b", 0x6061: "b"}


@dataclass(frozen=True)
class DriveSettings:
    """What the drive needs from an experiment config (plain values)."""

    node_id: int = 1
    period_s: float = 0.001
    cycle_mode: str = "immediate"
    plant_clock: str = "lockstep"
    command_delay_s: float = 0.001
    watchdog_s: float = 0.05  #: no RPDO this long while operation enabled: fault
    sync_timeout_s: float = 0.05  #: no SYNC this long while operation enabled: fault
    rated_torque_mnm: int = 1920  #: 0x6076
    max_torque_permille: int = 2000  #: 0x6072
    sync_overflow: int = 240  #: 0x1019: the SYNC counter runs 1..this

    @classmethod
    def from_config(cls, cfg: Any, *, plant_clock: str | None = None) -> DriveSettings:
        """From an ``ExperimentConfig``: rated torque half the drive limit, max twice rated."""
        limit = cfg.rig.drive.limit
        return cls(
            node_id=cfg.cia402.node_id,
            period_s=cfg.timing.period_s,
            cycle_mode=cfg.timing.cycle_mode,
            plant_clock=plant_clock or cfg.timing.plant_clock,
            command_delay_s=cfg.command_delay_s,
            watchdog_s=cfg.rig.watchdog_s,
            sync_timeout_s=cfg.rig.sync_timeout_s,
            rated_torque_mnm=max(1, round(limit * 500)),
            max_torque_permille=2000,
        )


class _Outbox:
    """The network the canopen SDO server answers through: frames collected, not sent."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.frames.append(
            can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)
        )


class Cia402Drive:
    """Plays one CiA 402 drive node. Feed it received frames; call :meth:`poll` between them."""

    def __init__(
        self,
        settings: DriveSettings,
        plant: Any,
        *,
        eds: str | Path | None = None,
        on_state: Callable[[dict], object] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        import canopen  # here: `hil emulate --help` needs none of it

        self.settings = settings
        self.plant = plant
        self.on_state = on_state
        self.clock = clock
        self.stats: Counter[str] = Counter()
        nid = settings.node_id
        self.node = canopen.LocalNode(nid, str(eds or EDS_PATH))
        self._outbox = _Outbox()
        self.node.sdo.network = self._outbox
        self.node._write_callbacks.clear()  # NMT and its heartbeat timer are this module's
        self.node.add_read_callback(self._read_object)
        self._store(0x6076, 0, "<I", settings.rated_torque_mnm)
        self._store(0x6072, 0, "<H", settings.max_torque_permille)
        self._store(0x1019, 0, "<B", settings.sync_overflow)
        self._sdo_rx, self._hb_id, self._emcy_id = 0x600 + nid, 0x700 + nid, 0x80 + nid
        self._lockstep = settings.plant_clock == "lockstep"
        self._immediate = settings.cycle_mode == "immediate"
        self.state_log: list[str] = []  #: the device control states entered, in order
        self._boot()

    # ---- the object dictionary ----------------------------------------------------------

    def _store(self, index: int, sub: int, fmt: str, value: int) -> None:
        self.node.data_store.setdefault(index, {})[sub] = struct.pack(fmt, value)

    def _value(self, index: int, sub: int = 0) -> int:
        """An object's value as the master wrote it (or the EDS default)."""
        obj = self.node._find_object(index, sub)
        raw = self.node.data_store.get(index, {}).get(sub)
        if raw is None:
            return obj.value if obj.value is not None else (obj.default or 0)
        return obj.decode_raw(raw)

    def _read_object(self, index: int, subindex: int, od: Any) -> int | None:
        """Live values for SDO reads of the drive's process objects (None: the stored one)."""
        live = {
            0x6041: lambda: self.statusword,
            0x6061: lambda: self.mode_display,
            0x6064: self._position,
            0x6077: self._torque_actual_permille,
            0x603F: lambda: self.error_code,
        }.get(index)
        return None if live is None else live()

    # ---- boot, NMT, heartbeat -----------------------------------------------------------

    def _boot(self) -> None:
        self.plant.reset()
        self.nmt = NMT_BOOT
        self.state = NOT_READY
        self._enter(SWITCH_ON_DISABLED)  # transition 1, automatic
        self.nmt = NMT_PRE_OPERATIONAL
        self._controlword = self._last_controlword = 0
        self._target_permille = 0
        self.error_code = 0
        self.mode_display = 0
        self._t = 0.0
        self._u = 0.0
        self._schedule: deque[tuple[float, float]] = deque()
        self._pending_sync_u: float | None = None
        self._ticks = 0
        self._last_counter: int | None = None
        self._t_sync = 0.0
        self._t0 = self.clock()
        self._last_sync: float | None = None
        self._last_rpdo: float | None = None
        self._next_heartbeat: float | None = None
        self._rpdo_layout: tuple[int, str, list[int]] | None = None
        self._tpdo_layout: tuple[int, str, list[int]] | None = None
        self._boot_frame_due = True

    def _enter(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self.state_log.append(state)
            self.stats[f"state_{state.replace(' ', '_')}"] += 1

    def _heartbeat_period_s(self) -> float:
        return self._value(0x1017) / 1000.0

    def _heartbeat_due(self, now: float) -> list[can.Message]:
        period = self._heartbeat_period_s()
        if period <= 0.0:
            self._next_heartbeat = None
            return []
        if self._next_heartbeat is None:
            self._next_heartbeat = now
        if now < self._next_heartbeat:
            return []
        self._next_heartbeat += period
        if self._next_heartbeat <= now:  # late: no catch-up burst
            self._next_heartbeat = now + period
        self.stats["heartbeats"] += 1
        return [_frame(self._hb_id, bytes([self.nmt]))]

    def _on_nmt(self, data: bytes, now: float) -> list[can.Message]:
        if len(data) < 2 or data[1] not in (0, self.settings.node_id):
            return []
        command = data[0]
        if command in (0x81, 0x82):  # reset node / communication: boot again
            self._boot()
            self._boot_frame_due = True
            return self._boot_message()
        new = _NMT_COMMANDS.get(command)
        if new is None:
            self.stats["nmt_unknown"] += 1
            return []
        out: list[can.Message] = []
        if self.nmt == NMT_OPERATIONAL and new != NMT_OPERATIONAL and self._drive_on():
            out.append(self._fault(EMCY_COMMUNICATION, now))  # PDOs stop: no silent drive
        self.nmt = new
        if new == NMT_OPERATIONAL:
            self._rpdo_layout = self._pdo_layout(0x1400, 0x1600)
            self._tpdo_layout = self._pdo_layout(0x1800, 0x1A00)
            self.mode_display = self._value(0x6060)
        return out

    def _boot_message(self) -> list[can.Message]:
        self._boot_frame_due = False
        return [_frame(self._hb_id, bytes([NMT_BOOT]))]

    def _pdo_layout(self, comm: int, mapping: int) -> tuple[int, str, list[int]] | None:
        """(COB-ID, struct format, mapped indices) of a PDO as the master mapped it."""
        cob_id = self._value(comm, 1)
        count = self._value(mapping, 0)
        if cob_id & 0x8000_0000 or count == 0:
            return None
        fmt, indices = "<", []
        for sub in range(1, count + 1):
            entry = self._value(mapping, sub)
            index, bits = entry >> 16, entry & 0xFF
            fmt += _SIGNED.get(index) or _PDO_FORMATS[bits]
            indices.append(index)
        return cob_id & 0x7FF, fmt, indices

    # ---- the sans-I/O face ---------------------------------------------------------------

    def start(self, now: float | None = None) -> list[can.Message]:
        """The boot-up message; call once when the bus is open."""
        self._t0 = self.clock() if now is None else now
        return self._boot_message()

    def stop(self) -> list[can.Message]:
        """Nothing: a drive switched off just goes silent (its heartbeat stops)."""
        return []

    def handle(self, msg: can.Message, now: float | None = None) -> list[can.Message]:
        """Frames to send in answer to one received frame."""
        now = self.clock() if now is None else now
        out = self._watchdogs(now)
        if msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id:
            return out
        can_id, data = msg.arbitration_id, bytes(msg.data)
        if can_id == 0x000:
            out.extend(self._on_nmt(data, now))
        elif can_id == self._sdo_rx:
            self.node.sdo.on_request(can_id, data, now)
            out.extend(self._outbox.frames)
            self._outbox.frames.clear()
        elif self.nmt == NMT_OPERATIONAL:
            out.extend(self._on_process(can_id, data, now))
        out.extend(self._outbox.frames)  # an EMCY of a fault-reset edge
        self._outbox.frames.clear()
        out.extend(self._heartbeat_due(now))
        return out

    def poll(self, now: float | None = None) -> list[can.Message]:
        """Watchdogs and the heartbeat; frames to send."""
        now = self.clock() if now is None else now
        return self._watchdogs(now) + self._heartbeat_due(now)

    def next_due(self) -> float:
        """When to poll next (the clock's time)."""
        due = [t for t in (self._next_heartbeat,) if t is not None]
        if self._drive_on():
            if self._last_sync is not None:
                due.append(self._last_sync + self.settings.sync_timeout_s)
            if self._last_rpdo is not None:
                due.append(self._last_rpdo + self.settings.watchdog_s)
        return min(due) if due else self.clock() + 0.05

    def inject_fault(self, code: int = EMCY_DEVICE_HARDWARE) -> list[can.Message]:
        """A drive fault now (a test's): fault reaction, torque to zero, EMCY ``code``."""
        return [self._fault(code, self.clock())]

    # ---- process data -------------------------------------------------------------------

    def _on_process(self, can_id: int, data: bytes, now: float) -> list[can.Message]:
        if can_id == SYNC_ID:
            return self._on_sync(data, now)
        layout = self._rpdo_layout
        if layout is not None and can_id == layout[0]:
            self._on_rpdo(layout, data, now)
        return []

    def _on_rpdo(self, layout: tuple[int, str, list[int]], data: bytes, now: float) -> None:
        _, fmt, indices = layout
        if len(data) != struct.calcsize(fmt):
            self.stats["rpdo_wrong_length"] += 1
            return
        values = dict(zip(indices, struct.unpack(fmt, data), strict=True))
        self.stats["rpdos"] += 1
        self._last_rpdo = now
        if 0x6040 in values:
            self._controlword_in(values[0x6040], now)
        if 0x6071 in values:
            self._target_permille = values[0x6071]
        self._command(self._torque_nm(), now)

    def _controlword_in(self, controlword: int, now: float) -> None:
        self._last_controlword, self._controlword = self._controlword, controlword
        state = next_state(self.state, controlword, self._last_controlword, self._qs_code())
        if state == OPERATION_ENABLED and self._value(0x6060) != MODE_CST:
            self.stats["enable_refused_mode"] += 1  # only cyclic synchronous torque is played
            state = self.state
        if state == SWITCH_ON_DISABLED and self.state == FAULT:
            self.error_code = 0
            self._store(0x1001, 0, "<B", 0)
            self._last_sync = now  # the SYNC timeout re-arms
            self._outbox.frames.append(self._emcy(EMCY_NO_ERROR))
        self._enter(state)

    def _qs_code(self) -> int:
        return self._value(0x605A)

    def _drive_on(self) -> bool:
        return self.state in (OPERATION_ENABLED, QUICK_STOP_ACTIVE)

    def _torque_nm(self) -> float:
        """The torque the drive applies now, N m (0 unless operation enabled)."""
        if self.state != OPERATION_ENABLED:
            return 0.0
        cap = self._value(0x6072)
        permille = max(-cap, min(cap, self._target_permille))
        sign = -1.0 if self._value(0x607E) & 0x80 else 1.0
        return sign * permille * self._value(0x6076) * 1e-6

    def _torque_actual_permille(self) -> int:
        sign = -1 if self._value(0x607E) & 0x80 else 1
        return sign * round(self._u * 1e6 / self._value(0x6076))

    def _position(self) -> int:
        count = self.plant.encoder_count()
        return -count if self._value(0x607E) & 0x80 else count

    @property
    def statusword(self) -> int:
        sw = STATUSWORD_BITS[self.state] | SW_REMOTE
        if self.state == OPERATION_ENABLED:
            sw |= SW_TARGET_TORQUE_USED
            if self._value(0x6072) < abs(self._target_permille) or self.plant.drive_saturated:
                sw |= SW_INTERNAL_LIMIT
        return sw

    # ---- plant time and commands (as the hilrig emulator's clocks) ---------------------

    def _advance_to(self, t: float) -> None:
        self._t, self._u = advance_plant(self.plant, self._schedule, self._t, self._u, t)

    def _command(self, u: float, now: float) -> None:
        if self._lockstep:
            t_act = max(self._t_sync + self.settings.command_delay_s, self._t)
            self._schedule.append((t_act, u))
        elif self._immediate:
            self._advance_to(now - self._t0)
            self._u = u
        else:
            self._pending_sync_u = u

    def _zero_torque(self) -> None:
        self._schedule.clear()
        self._pending_sync_u = None
        self._u = 0.0

    def _on_sync(self, data: bytes, now: float) -> list[can.Message]:
        self.stats["syncs"] += 1
        self._last_sync = now
        self._ticks += self._sync_ticks(data)
        if self._lockstep:
            self._t_sync = self._ticks * self.settings.period_s
        else:
            self._t_sync = now - self._t0
        self._advance_to(self._t_sync)
        frame = self._tpdo()
        if not self._lockstep and not self._immediate and self._pending_sync_u is not None:
            self._u, self._pending_sync_u = self._pending_sync_u, None
        self._record(data)
        return [] if frame is None else [frame]

    def _sync_ticks(self, data: bytes) -> int:
        """Periods since the last SYNC by its counter (1 without one, 0 for a repeat)."""
        if not data:
            return 1
        counter = data[0]
        last, self._last_counter = self._last_counter, counter
        if last is None:
            return 0
        delta = (counter - last) % self.settings.sync_overflow
        if delta == 0:
            self.stats["repeated_sync"] += 1
        return delta

    def _tpdo(self) -> can.Message | None:
        layout = self._tpdo_layout
        if layout is None:
            return None
        cob_id, fmt, indices = layout
        live = {
            0x6041: self.statusword,
            0x6064: self._position(),
            0x6077: self._torque_actual_permille(),
            0x6061: self.mode_display,
        }
        return _frame(cob_id, struct.pack(fmt, *(live.get(i, 0) for i in indices)))

    def _record(self, data: bytes) -> None:
        if self.on_state is None:
            return
        self.on_state(
            {
                "seq": self._ticks,
                "tick": self._ticks,
                "plant_time_s": self._t_sync,
                "count": self.plant.encoder_count(),
                "input": self._u,
                "statusword": self.statusword,
                "drive_state": self.state,
                **self.plant.state(),
            }
        )

    # ---- faults -------------------------------------------------------------------------

    def _automatic(self) -> None:
        """The transitions the drive makes by itself once the torque is off (it went to zero
        on entering): 14 and, with option codes 0-4, 12."""
        if self.state == FAULT_REACTION_ACTIVE:
            self._enter(FAULT)
        elif self.state == QUICK_STOP_ACTIVE and self._qs_code() in QUICK_STOP_TO_DISABLED:
            self._enter(SWITCH_ON_DISABLED)

    def _watchdogs(self, now: float) -> list[can.Message]:
        self._automatic()
        if not self._drive_on():
            return []
        s = self.settings
        if self._last_sync is not None and now - self._last_sync > s.sync_timeout_s:
            return [self._fault(EMCY_COMMUNICATION, now)]
        if self._last_rpdo is not None and now - self._last_rpdo > s.watchdog_s:
            return [self._fault(EMCY_RPDO_TIMEOUT, now)]
        return []

    def _fault(self, code: int, now: float) -> can.Message:
        if not self._lockstep:
            self._advance_to(now - self._t0)
        self._zero_torque()
        self.error_code = code
        self._store(0x1001, 0, "<B", 0x01)  # generic error
        self.stats[f"fault_{code:#06x}"] += 1
        self._enter(FAULT_REACTION_ACTIVE)  # 13
        return self._emcy(code)

    def _emcy(self, code: int) -> can.Message:
        register = self._value(0x1001)
        return _frame(self._emcy_id, struct.pack("<HB5x", code, register))

    def counters(self) -> dict[str, Any]:
        """Everything counted so far (for the exit summary)."""
        return {**dict(self.stats), "state": self.state, "nmt": self.nmt}


def _frame(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
