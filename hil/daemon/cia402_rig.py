"""The CiA 402 rig profile: a CANopen drive in cyclic synchronous torque under the same loop.

:class:`Cia402RigLink` implements :class:`~hil.daemon.rig.RigLink` (docs/cia402.md):

- :meth:`~Cia402RigLink.start_up` (once, before the loop runs): NMT pre-operational; by SDO
  (canopen's SDO client, its notifier thread running only now) the rated torque 0x6076 and
  max torque 0x6072 are read, polarity 0x607E, quick-stop option code 0x605A, modes of
  operation 0x6060 = 10, the producer heartbeat 0x1017 and the PDO mappings are written
  (RPDO1: controlword 0x6040 + target torque 0x6071; TPDO1: statusword 0x6041 + position
  actual 0x6064 + torque actual 0x6077, transmitted on every SYNC); then the notifier is
  stopped and NMT operational sent. From then on every frame goes through the loop's own
  ``recv``: no canopen thread is on the per-cycle path.
- Per cycle: :meth:`start_cycle` sends SYNC (with a counter 1..240) at the loop's deadline;
  :meth:`read` waits for the TPDO (the first one after SYNC(n) is n's: a TPDO has no seq,
  one that arrives between cycles is counted stale); :meth:`command` sends the RPDO.
- Rig time is the SYNC counter's: n x T (in us, mod 2^16). The drive samples at SYNC and
  the daemon sends SYNC at its absolute deadlines, so the sample interval is the deadline
  interval; the frame's receive time would add the drive's answer jitter to it.
- The controlword follows the supervisor (:meth:`follow`) and the statusword, decoded with
  canopen's CiA 402 tables (``State402``): an enabled command walks switch on disabled ->
  ready to switch on -> switched on -> operation enabled (torque only there); not enabled:
  shutdown (ready to switch on), or in the daemon's FAULT quick stop from operation enabled,
  then disable voltage; the supervisor's fault-reset level is controlword bit 7 (its edges
  are the supervisor's). The drive's fault is the measurement's fault bit.
- The drive's heartbeat (0x700 + id) is reported as the rig heartbeat (boot-up: state
  ``boot_up`` and a new boot counter; not operational: ``fault``), so the supervisor's
  heartbeat timeout applies; an EMCY is reported as ``emcy`` with its code (0x0000:
  ``no_error``).
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

from drivers.encoder import RIG_TIME_WRAP_US, to_counter
from hil.daemon.cycle import Command, CommandMode, Measurement, RigStatus, State
from hil.daemon.rig import EventHook, FrameHook

SYNC_ID = 0x080
#: SYNC counter overflow (CiA 301: 2..240); the counter runs 1..SYNC_OVERFLOW
SYNC_OVERFLOW = 240
MODE_CST = 10
POLARITY = {"normal": 0x00, "reversed": 0xC0}
#: the PDO layouts (little-endian): RPDO1 controlword u16, target torque i16; TPDO1
#: statusword u16, position actual i32, torque actual i16
RPDO_MAP = ((0x6040, 16), (0x6071, 16))
TPDO_MAP = ((0x6041, 16), (0x6064, 32), (0x6077, 16))
_RPDO = struct.Struct("<Hh")
_TPDO = struct.Struct("<Hih")
SW_INTERNAL_LIMIT = 1 << 11
NMT_STATES = {0x00: "boot_up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
#: drive states in which the daemon must not leave the drive enabled
_DRIVE_FAULT = frozenset({"FAULT", "FAULT REACTION ACTIVE"})


class Cia402StartError(Exception):
    """The drive did not start up (an SDO aborted or timed out, an object it lacks)."""


@dataclass(frozen=True)
class Cia402Settings:
    """What the link needs from an experiment config (plain values)."""

    node_id: int = 1
    eds: str | None = None
    rated_torque_nm: float | None = None
    polarity: int = 0x00
    quick_stop_option_code: int = 2
    heartbeat_ms: int = 100
    sdo_timeout_s: float = 0.5
    period_s: float = 0.001
    counter_bits: int = 32
    output_max_nm: float = 3.84

    @classmethod
    def from_config(cls, cfg) -> Cia402Settings:
        c = cfg.cia402
        return cls(
            node_id=c.node_id,
            eds=c.eds,
            rated_torque_nm=c.rated_torque_nm,
            polarity=POLARITY[c.polarity],
            quick_stop_option_code=c.quick_stop_option_code,
            heartbeat_ms=c.heartbeat_ms,
            sdo_timeout_s=c.sdo_timeout_s,
            period_s=cfg.timing.period_s,
            counter_bits=cfg.encoder.counter_bits,
            output_max_nm=max(abs(cfg.limits.output_max), abs(cfg.limits.lower)),
        )

    @property
    def eds_path(self) -> str:
        """The config's EDS, or the standard object list the package ships (package data of
        plant_emulator, found without importing it: the daemon does not import the rig)."""
        from importlib.resources import files

        return self.eds or str(files("plant_emulator") / "cia402.eds")

    def check_eds(self) -> None:
        """A ConfigError (exit 2, before any bus) for an EDS that cannot be read or parsed,
        or that lacks an object the profile uses."""
        import canopen

        from hil.schema import ConfigError

        try:
            od = canopen.import_od(self.eds_path, self.node_id)
        except Exception as exc:
            raise ConfigError("cia402.eds", self.eds, f"is not a readable EDS/DCF: {exc}") from None
        used = (0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x605A, 0x6060, 0x6072, 0x6076, 0x607E)
        missing = [
            f"{i:#06x}" for i in (*used, *(i for i, _ in RPDO_MAP + TPDO_MAP)) if i not in od
        ]
        if missing:
            raise ConfigError(
                "cia402.eds",
                self.eds,
                f"lacks objects the cia402 profile uses: {', '.join(missing)}",
            )

    def filters(self) -> list[dict]:
        """What the daemon receives: TPDO1, EMCY, heartbeat, SDO answers."""
        nid = self.node_id
        ids = (0x180 + nid, 0x080 + nid, 0x700 + nid, 0x580 + nid)
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


def drive_state(statusword: int) -> str:
    """The statusword's device control state, by canopen's CiA 402 table."""
    from canopen.profiles.p402 import State402

    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "UNKNOWN"


def _walk_up(state: str) -> int:
    """The controlword of the next step towards operation enabled (canopen's tables); a
    drive fault is left alone (only the supervisor's reset edges clear it)."""
    from canopen.profiles.p402 import State402

    if state == "OPERATION ENABLED":
        return State402.CW_OPERATION_ENABLED
    if state in _DRIVE_FAULT or state == "UNKNOWN":
        return State402.CW_DISABLE_VOLTAGE
    nxt = State402.next_state_indirect(state)
    return State402.TRANSITIONTABLE.get((state, nxt), State402.CW_DISABLE_VOLTAGE)


def controlword_for(command: Command, drive: str, supervisor: State | None) -> int:
    """Cycle's controlword: the supervisor's wish (its command and state) against the drive's
    state. The table is in docs/cia402.md, "State mapping"."""
    from canopen.profiles.p402 import State402

    if command.fault_reset:
        return State402.CW_SWITCH_ON_DISABLED  # bit 7: the supervisor makes the edges
    if command.enable and command.mode is CommandMode.TORQUE:
        return _walk_up(drive)
    if supervisor is State.FAULT:
        if drive == "OPERATION ENABLED":
            return State402.CW_QUICK_STOP  # transition 11
        return State402.CW_DISABLE_VOLTAGE  # 12, 9, 10, 7: to switch on disabled
    if drive in _DRIVE_FAULT or drive == "QUICK STOP ACTIVE":
        return State402.CW_DISABLE_VOLTAGE
    return State402.CW_SHUTDOWN  # 2, 6, 8: ready to switch on, no torque


class Cia402RigLink:
    """A CiA 402 drive over a python-can bus (:class:`~drivers.bus.RigBus`); see the module."""

    def __init__(
        self,
        bus,
        protocol=None,  # the hilrig Protocol the loop passes; unused here
        *,
        on_event: EventHook,
        on_frame: FrameHook | None = None,
        boot_counter: int = 0,
        settings: Cia402Settings,
    ):
        self.bus = bus
        self.settings = settings
        self._on_event = on_event
        self._on_frame = on_frame
        nid = settings.node_id
        self._tpdo_id, self._emcy_id, self._hb_id = 0x180 + nid, 0x080 + nid, 0x700 + nid
        self._rpdo_id = 0x200 + nid
        self.heartbeat_period_s = 0.1  # the loop's call; CANopen has no master heartbeat here
        self.stale = 0
        self.foreign_sync = 0  # CANopen: another SYNC producer is not detected (docs/daemon.md)
        self.rig_boot_counter: int | None = None
        self.reports: list[tuple[str, str, int | None]] = []
        self.rig_events: Counter[str] = Counter()
        self._malformed: Counter[str] = Counter()
        self._boots = 0
        self._nmt: str | None = None
        self.statusword = 0
        self.drive = "UNKNOWN"
        #: (cycle, drive state) at each change of the drive's state, as the statusword said
        self.drive_states: list[tuple[int, str]] = []
        self.rated_torque_nm = settings.rated_torque_nm or 1.0
        self.max_torque_permille = 1000
        self._supervisor_state: Callable[[], State] | None = None
        self._n = 0
        self._rig_time_per_n_us = settings.period_s * 1e6

    def follow(self, supervisor) -> None:
        """Take the supervisor's state into the controlword (its FAULT: quick stop)."""
        self._supervisor_state = lambda: supervisor.state

    # ---- start-up -----------------------------------------------------------------------

    def start_up(self) -> None:
        """NMT, SDO reads and writes, PDO mapping, NMT operational (see the module)."""
        import canopen

        s = self.settings
        network = canopen.Network(_StartBus(self.bus))
        network.NOTIFIER_CYCLE = 0.02  # its thread stops within this once start-up is done
        try:
            node = network.add_node(s.node_id, s.eds_path)
        except Exception as exc:
            raise Cia402StartError(f"cia402.eds = {s.eds_path!r}: {exc}") from None
        node.sdo.RESPONSE_TIMEOUT = s.sdo_timeout_s
        node.sdo.MAX_RETRIES = 1  # one try (canopen counts the first send; 0 never ends)
        self._nmt_command(0x80)  # pre-operational: SDO only, PDOs stopped
        network.connect()
        try:
            self._configure(node)
        finally:
            network.notifier.stop(1.0)
        self._nmt_command(0x01)  # operational
        self._on_event(
            "info",
            f"cia402: node {s.node_id} operational, cyclic synchronous torque, rated torque "
            f"{self.rated_torque_nm:g} Nm, max torque {self.max_torque_permille} per mille",
        )

    def _configure(self, node) -> None:
        s = self.settings
        sdo = _Sdo(node, s.node_id)
        rated = sdo.read(0x6076) * 1e-3  # mN m
        self.max_torque_permille = sdo.read(0x6072)
        if s.rated_torque_nm is None:
            if rated <= 0:
                raise Cia402StartError(f"node {s.node_id}: motor rated torque 0x6076 is {rated}")
            self.rated_torque_nm = rated
        elif abs(rated - s.rated_torque_nm) > 0.01 * s.rated_torque_nm:
            self._on_event(
                "warning",
                f"cia402.rated_torque_nm = {s.rated_torque_nm:g} Nm, the drive's 0x6076 says "
                f"{rated:g} Nm: the config's is used",
            )
        peak = self.max_torque_permille * self.rated_torque_nm * 1e-3
        if s.output_max_nm > peak:
            self._on_event(
                "warning", f"limits beyond the drive's max torque 0x6072 ({peak:g} Nm): it clamps"
            )
        sdo.write(0x607E, 0, s.polarity)
        sdo.write(0x605A, 0, s.quick_stop_option_code)
        sdo.write(0x6060, 0, MODE_CST)
        sdo.write(0x1017, 0, s.heartbeat_ms)
        self._map(sdo, 0x1400, 0x1600, self._rpdo_id, RPDO_MAP)
        self._map(sdo, 0x1800, 0x1A00, self._tpdo_id, TPDO_MAP)

    @staticmethod
    def _map(sdo: _Sdo, comm: int, mapping: int, cob_id: int, entries) -> None:
        """A PDO mapped by SDO, the standard's order: invalid, mapping, type 1 (every SYNC),
        valid."""
        sdo.write(comm, 1, cob_id | 0x8000_0000)
        sdo.write(mapping, 0, 0)
        for sub, (index, bits) in enumerate(entries, start=1):
            sdo.write(mapping, sub, (index << 16) | bits)
        sdo.write(mapping, 0, len(entries))
        sdo.write(comm, 2, 1)
        sdo.write(comm, 1, cob_id)

    def _nmt_command(self, command: int) -> None:
        self._send(can.Message(arbitration_id=0, data=[command, self.settings.node_id]))

    # ---- out ----------------------------------------------------------------------------

    def _send(self, msg: can.Message) -> None:
        msg.is_extended_id = False
        self.bus.send(msg)
        if self._on_frame is not None:
            self._on_frame(msg, "tx")

    def start_cycle(self, n: int) -> None:
        self._n = n
        self._send(can.Message(arbitration_id=SYNC_ID, data=[n % SYNC_OVERFLOW + 1]))

    def command(self, n: int, command: Command) -> None:
        sup = self._supervisor_state() if self._supervisor_state is not None else None
        cw = controlword_for(command, self.drive, sup)
        permille = 0
        if (
            cw == 0x000F
            and self.drive == "OPERATION ENABLED"
            and command.mode is CommandMode.TORQUE
        ):
            permille = self._permille(command.value)
        self._send(can.Message(arbitration_id=self._rpdo_id, data=_RPDO.pack(cw, permille)))

    def _permille(self, torque_nm: float) -> int:
        """N m as target torque 0x6071: per mille of rated, within max torque and INTEGER16."""
        cap = min(self.max_torque_permille, 32767)
        p = round(torque_nm * 1000.0 / self.rated_torque_nm)
        return max(-cap, min(cap, p))

    def heartbeat(self, state: str) -> None:
        """Nothing on the bus: the drive watches SYNC and the RPDO, not a master heartbeat."""

    # ---- in -----------------------------------------------------------------------------

    def read(self, n: int, timeout_left: Callable[[], float]) -> Measurement | None:
        while (msg := self.bus.recv(timeout_left())) is not None:
            m = self._receive(msg, n)
            if m is not None:
                return m
        return None

    def drain(self) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            if self._receive(msg, self._n) is not None:
                self.stale += 1  # a TPDO between cycles is late

    def _receive(self, msg: can.Message, n: int) -> Measurement | None:
        if self._on_frame is not None:
            self._on_frame(msg, "rx")
        if msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id:
            self._malformed["not_a_drive_frame"] += 1
            return None
        can_id = msg.arbitration_id
        if can_id == self._tpdo_id:
            return self._tpdo(bytes(msg.data), n)
        if can_id == self._hb_id:
            self._heartbeat_in(bytes(msg.data))
        elif can_id == self._emcy_id:
            self._emcy_in(bytes(msg.data))
        return None

    def _tpdo(self, data: bytes, n: int) -> Measurement | None:
        if len(data) != _TPDO.size:
            self._malformed["tpdo_length"] += 1
            return None
        statusword, position, _torque = _TPDO.unpack(data)
        self._statusword_in(statusword, n)
        status = 0
        if self.drive == "OPERATION ENABLED":
            status |= RigStatus.ENABLED
        if self.drive in _DRIVE_FAULT:
            status |= RigStatus.FAULT
        if statusword & SW_INTERNAL_LIMIT:
            status |= RigStatus.DRIVE_SATURATED
        rig_time_us = round(n * self._rig_time_per_n_us) % RIG_TIME_WRAP_US
        return Measurement(to_counter(position, self.settings.counter_bits), rig_time_us, status)

    def _statusword_in(self, statusword: int, n: int) -> None:
        self.statusword = statusword
        state = drive_state(statusword)
        if state != self.drive:
            self._on_event("info", f"cia402: drive {self.drive.lower()} -> {state.lower()}")
            self.drive = state
            self.drive_states.append((n, state))

    def _heartbeat_in(self, data: bytes) -> None:
        if len(data) != 1:
            self._malformed["heartbeat_length"] += 1
            return
        nmt = NMT_STATES.get(data[0] & 0x7F, f"{data[0]:#04x}")
        if nmt == "boot_up":
            self._boots += 1
            self._on_event("warning" if self._boots > 1 else "info", "cia402: drive boot-up")
        if nmt != self._nmt:
            if self._nmt is not None:
                self._on_event("info", f"cia402: drive NMT {self._nmt} -> {nmt}")
            self._nmt = nmt
        self.rig_boot_counter = self._boots
        state = nmt if nmt in ("boot_up", "operational") else "fault"
        self.reports.append(("heartbeat", state, self._boots))

    def _emcy_in(self, data: bytes) -> None:
        if len(data) != 8:
            self._malformed["emcy_length"] += 1
            return
        code = int.from_bytes(data[:2], "little")
        name = "no_error" if code == 0 else f"{code:#06x}"
        self.rig_events[f"emcy_{name}"] += 1
        self.reports.append(("emcy", name, None))
        self._on_event(
            "info" if code == 0 else "warning", f"rig EMCY {name} (register {data[2]:#04x})"
        )

    def malformed(self) -> dict[str, int]:
        return dict(self._malformed)


class _StartBus:
    """The loop's bus as canopen's network wants one during start-up (send, recv, a name)."""

    def __init__(self, bus):
        self._bus = bus
        self.channel_info = str(
            getattr(bus, "channel_info", None) or getattr(bus.bus, "channel_info", "bus")
        )

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._bus.recv(timeout)

    def fileno(self) -> int:
        raise NotImplementedError  # python-can's Notifier: a reader thread, no event loop


class _Sdo:
    """SDO reads and writes by index, typed by the EDS; failures as :class:`Cia402StartError`."""

    def __init__(self, node, node_id: int):
        self.node = node
        self.node_id = node_id

    def _var(self, index: int, sub: int):
        od = self.node.object_dictionary
        if index not in od:
            raise Cia402StartError(f"node {self.node_id}: the EDS has no object {index:#06x}")
        obj = od[index]
        return obj if not hasattr(obj, "subindices") else obj[sub]

    def read(self, index: int, sub: int = 0) -> int:
        var = self._var(index, sub)
        try:
            return var.decode_raw(self.node.sdo.upload(index, sub))
        except Exception as exc:
            raise Cia402StartError(
                f"node {self.node_id}: SDO read {index:#06x}:{sub}: {exc}"
            ) from None

    def write(self, index: int, sub: int, value: int) -> None:
        var = self._var(index, sub)
        try:
            self.node.sdo.download(index, sub, var.encode_raw(value))
        except Exception as exc:
            raise Cia402StartError(
                f"node {self.node_id}: SDO write {index:#06x}:{sub} = {value}: {exc}"
            ) from None


def cia402_profile(cfg) -> Callable[..., Cia402RigLink]:
    """The loop's ``rig_profile`` for a cia402 config."""
    settings = Cia402Settings.from_config(cfg)

    def make(bus, protocol=None, **kw) -> Cia402RigLink:
        return Cia402RigLink(bus, protocol, settings=settings, **kw)

    return make
