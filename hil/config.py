"""Experiment configs: YAML (safe_load only) to frozen, typed, validated dataclasses.

One file describes one experiment: bus, timing, controller, limits, rig, encoder, setpoint
and logging. Everything is checked before anything touches a bus; a bad value raises
:class:`~hil.schema.ConfigError` naming the file, the key path, the value and what is
allowed, and the CLI exits with status 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Literal

import yaml

from drivers.encoder import EncoderParams
from hil.schema import ConfigError, from_mapping, key_text, to_plain
from plant_emulator.delay import check_command_delay
from plant_emulator.params import RigConfig

SCHEMA_VERSION = 1

#: size bounds (documented in the reference, checked at load; see docs in the fields)
#: the Linux kernel's largest CONFIG_NR_CPUS
MAX_CPUS = 8192
#: short-memory GL: a 2(L+1) float buffer and an O(L) dot product per step (1e6: 16 MB and
#: ~1 ms, a whole period at 1 kHz); constant_cost keeps a ring of L+1 samples, O(1) per step
MAX_GL_MEMORY = 1_000_000
MAX_CC_MEMORY = 10_000_000
#: a day: a run longer than that is a mistake in the unit
MAX_DURATION_S = 86_400
#: cycles of one run (duration_s / period_s): the result keeps ~40 B per cycle (400 MB here)
MAX_CYCLES = 10_000_000
#: |gain| of any controller gain: far beyond any tuning for these rigs (Kp 18, Ki 72)
MAX_GAIN = 1e6
GAIN = {"ge": -MAX_GAIN, "le": MAX_GAIN}
#: frequencies (approximation band, prewarp): 1e6 rad/s is beyond Nyquist at T = 0.1 ms
MAX_RAD_S = 1e6
#: command limits in Nm or the rig's unit (V); 1e4: a bench drive is far below it
MAX_COMMAND = 1e4
#: setpoint speeds: 1e5 rad/s is ~1 million rpm, above any motor
MAX_SPEED_RAD_S = 1e5
#: experiment names go into log file names
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}"


def _check_memory(memory: int | None, plain_gl: bool) -> None:
    if plain_gl and memory is not None and memory > MAX_GL_MEMORY:
        raise ConfigError(
            "memory_length",
            memory,
            f"must be <= {MAX_GL_MEMORY} for plain GL (O(L) per step); "
            f"constant_cost takes up to {MAX_CC_MEMORY}",
        )


def check_cycles(duration_s: float, period_s: float, key: str) -> None:
    """A ConfigError if a run of ``duration_s`` at ``period_s`` exceeds :data:`MAX_CYCLES`."""
    if duration_s / period_s > MAX_CYCLES:
        raise ConfigError(
            key,
            duration_s,
            f"is {duration_s / period_s:.3g} cycles of {period_s:g} s: at most {MAX_CYCLES:.0e}",
        )


#: the shipped configs: package ``hil_configs`` (top-level ``configs/``, mapped in pyproject.toml)
CONFIG_DIR = Path(files("hil_configs"))  # a real folder: setuptools installs unpacked
DEFAULT_CONFIG = CONFIG_DIR / "ma_hori_stable.yaml"


@dataclass(frozen=True)
class BusConfig:
    """A python-can bus, chosen the python-can way; CLI -i/-c/-b override these."""

    interface: str | None = field(
        default=None,
        metadata={
            "doc": "python-can interface (socketcan, virtual, pcan, kvaser...); null: python-can config/CAN_INTERFACE",
            "max_length": 64,
        },
    )
    channel: str | None = field(
        default=None,
        metadata={
            "doc": "channel, e.g. can0 or vcan0; null: python-can config/CAN_CHANNEL",
            "max_length": 256,
        },
    )
    bitrate: int | None = field(
        default=None,
        metadata={
            "doc": "bitrate passed to python-can (CLI -b wins); null: none passed, python-can's CAN_BITRATE or config file or the interface's default. The bus-load check uses the bitrate in effect: SocketCAN's own, else this one (nominal on vcan and virtual; 1 Mbit/s if null)",
            "unit": "bit/s",
            "gt": 0,
            "le": 1_000_000,
        },
    )
    context: str | None = field(
        default=None, metadata={"doc": "python-can config file section to use", "max_length": 256}
    )
    node_id: int = field(default=1, metadata={"doc": "rig node id N", "ge": 1, "le": 15})
    id_base: int = field(
        default=0x100,
        metadata={
            "doc": "id base: SYNC base+0x10, ENCODER base+0x20+N, COMMAND +0x30+N, HEARTBEAT +0x40+N, EMCY +0x50+N",
            "ge": 0,
            "le": 0x6A0,
        },
    )
    max_bus_load: float = field(
        default=0.6,
        metadata={
            "doc": "refuse a plan whose frames per cycle exceed this share of the bus",
            "gt": 0,
            "le": 1,
        },
    )
    receive_buffer_bytes: int = field(
        default=8 * 1024 * 1024,
        metadata={
            "doc": "socket receive buffer (SO_RCVBUFFORCE where allowed; 256 MiB: a minute of a full 1 Mbit/s bus, many times over)",
            "unit": "B",
            "gt": 0,
            "le": 1 << 28,
        },
    )


@dataclass(frozen=True)
class RealtimeConfig:
    """Real-time knobs for the daemon's process on a rig PC (ignored in lockstep)."""

    sched_fifo_priority: int | None = field(
        default=None,
        metadata={"doc": "SCHED_FIFO priority, null = normal scheduling", "ge": 1, "le": 99},
    )
    cpu_affinity: tuple[int, ...] | None = field(
        default=None,
        metadata={
            "doc": f"CPUs the loop may run on, each 0..{MAX_CPUS - 1} (the kernel's NR_CPUS maximum)",
            "max_items": MAX_CPUS,
        },
    )
    lock_memory: bool = field(default=False, metadata={"doc": "mlockall() at start"})
    timer_slack_ns: int = field(
        default=1000,
        metadata={
            "doc": "PR_SET_TIMERSLACK for the loop thread (at most 1 ms: the shortest period's worth)",
            "unit": "ns",
            "ge": 1,
            "le": 1_000_000,
        },
    )
    gil_switch_interval_s: float = field(
        default=0.0001,
        metadata={"doc": "sys.setswitchinterval for the daemon", "unit": "s", "gt": 0, "le": 1.0},
    )
    spin_us: float = field(
        default=60.0,
        metadata={
            "doc": "busy-wait before each deadline after sleeping (covers wake-up latency and timer slack; holds the GIL)",
            "unit": "us",
            "ge": 0,
            "le": 1000,
        },
    )

    def __post_init__(self) -> None:
        for i, cpu in enumerate(self.cpu_affinity or ()):
            if not 0 <= cpu < MAX_CPUS:
                raise ConfigError(f"cpu_affinity[{i}]", cpu, f"must be >= 0 and < {MAX_CPUS}")


@dataclass(frozen=True)
class TimingConfig:
    """The cycle: period, when a command takes effect, and how the plant's clock runs."""

    period_s: float = field(
        default=0.001, metadata={"doc": "control period T", "unit": "s", "gt": 0, "le": 1.0}
    )
    cycle_mode: Literal["immediate", "synchronous"] = field(
        default="immediate",
        metadata={"doc": "immediate: rig applies COMMAND(n) on arrival; synchronous: at SYNC(n+1)"},
    )
    plant_clock: Literal["lockstep", "realtime"] = field(
        default="lockstep",
        metadata={
            "doc": "emulator plant time: lockstep (seq delta x T per SYNC) or realtime (monotonic clock)"
        },
    )
    computation_delay_s: float | None = field(
        default=None,
        metadata={
            "doc": "lockstep: command of cycle n acts from t_n + d; null = T in synchronous mode (required > 0 in immediate mode)",
            "unit": "s",
            "ge": 0,
        },
    )
    encoder_timeout_s: float = field(
        default=0.0006,
        metadata={
            "doc": "realtime: how long to wait for ENCODER(n) before repeating the last measurement",
            "unit": "s",
            "gt": 0,
            "le": 1.0,
        },
    )
    max_missed_cycles: int = field(
        default=10,
        metadata={
            "doc": "consecutive missing/late ENCODER frames before mode 0 and FAULT",
            "ge": 1,
            "le": 100_000,
        },
    )
    lockstep_abort_s: float = field(
        default=2.0,
        metadata={
            "doc": "lockstep: wall-clock wait for ENCODER before faulting",
            "unit": "s",
            "gt": 0,
            "le": 3600,
        },
    )
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)

    def __post_init__(self) -> None:
        d = self.computation_delay_s
        if d is not None and d > 1.0:  # the rest of the delay rule is plant_emulator/delay.py
            raise ConfigError("computation_delay_s", d, "must be <= 1.0 s (the longest period)")


@dataclass(frozen=True)
class PidkConfig:
    """Ma & Hori set-point-I PID^k: I on the error, P and D^k on the measured speed."""

    type: Literal["pidk"] = "pidk"
    kp: float = field(
        default=0.9754, metadata={"doc": "proportional gain on the measured speed", **GAIN}
    )
    ki: float = field(default=72.178, metadata={"doc": "integral gain on the error", **GAIN})
    kd: float = field(
        default=-0.00278, metadata={"doc": "gain of D^k on the measured speed", **GAIN}
    )
    k: float = field(default=1.0, metadata={"doc": "derivative order k", "gt": 0, "le": 2})
    memory_length: int | None = field(
        default=100,
        metadata={
            "doc": f"GL memory L/T in samples; null = full memory (short_memory_gl: O(n) per step, grows; constant_cost: fitted to 1e8 samples); short_memory_gl at most {MAX_GL_MEMORY}",
            "ge": 1,
            "le": MAX_CC_MEMORY,
        },
    )
    realisation: Literal["short_memory_gl", "constant_cost"] = field(
        default="short_memory_gl", metadata={"doc": "how D^k is computed"}
    )

    def __post_init__(self) -> None:
        _check_memory(self.memory_length, self.realisation == "short_memory_gl")


@dataclass(frozen=True)
class FopiConfig:
    """Dulf et al. FO-PI: C(s) = Kp + Ki / s^alpha."""

    type: Literal["fopi"] = "fopi"
    kp: float = field(default=0.0016004, metadata={"doc": "proportional gain", **GAIN})
    ki: float = field(default=0.044671, metadata={"doc": "fractional integral gain", **GAIN})
    alpha: float = field(default=0.95, metadata={"doc": "integral order alpha", "gt": 0, "lt": 2})
    realisation: Literal["crone1", "oustaloup", "gl", "constant_cost"] = field(
        default="crone1", metadata={"doc": "how s^-alpha (or s^(1-alpha) when split) is realised"}
    )
    split: bool = field(
        default=True,
        metadata={"doc": "Ki s^(1-alpha) then a true integrator (keeps zero steady-state error)"},
    )
    approx_order: int = field(
        default=2,
        metadata={
            "doc": "crone1: zero/pole pairs; oustaloup: N (2N+1 pairs); beyond 10 the poles crowd z = 1 and the fit gains nothing",
            "ge": 1,
            "le": 10,
        },
    )
    band_rad_s: tuple[float, float] = field(
        default=(0.3, 30.0),
        metadata={
            "doc": f"approximation band [wb, wh], 0 < wb < wh <= {MAX_RAD_S:g}",
            "unit": "rad/s",
        },
    )
    discretisation: Literal["tustin", "zoh"] = field(
        default="tustin", metadata={"doc": "discretisation of the rational approximant"}
    )
    prewarp_rad_s: float | None = field(
        default=None,
        metadata={
            "doc": "Tustin prewarp frequency, null = none",
            "unit": "rad/s",
            "gt": 0,
            "le": MAX_RAD_S,
        },
    )
    memory_length: int | None = field(
        default=10000,
        metadata={
            "doc": f"gl/constant_cost memory L/T; null = full; gl at most {MAX_GL_MEMORY}",
            "ge": 1,
            "le": MAX_CC_MEMORY,
        },
    )

    def __post_init__(self) -> None:
        wb, wh = self.band_rad_s
        if not 0 < wb < wh <= MAX_RAD_S:
            raise ConfigError(
                "band_rad_s", list(self.band_rad_s), f"needs 0 < wb < wh <= {MAX_RAD_S:g} rad/s"
            )
        _check_memory(self.memory_length, self.realisation == "gl")
        if not self.split and self.realisation in ("crone1", "oustaloup") and self.alpha >= 1:
            raise ConfigError(
                "alpha",
                self.alpha,
                "must be < 1 for a non-split crone1/oustaloup realisation (use split: true)",
            )


@dataclass(frozen=True)
class PiConfig:
    """Integer PI, e.g. Kessler's 1/(Ti s): kp = 0, ki = 1/Ti."""

    type: Literal["pi"] = "pi"
    kp: float = field(default=0.0, metadata={"doc": "proportional gain", **GAIN})
    ki: float = field(default=1.0 / 23.377, metadata={"doc": "integral gain", **GAIN})


@dataclass(frozen=True)
class PidConfig:
    """Integer PID through the same interface (CDM gains by default)."""

    type: Literal["pid"] = "pid"
    kp: float = field(default=0.9754, metadata={"doc": "proportional gain", **GAIN})
    ki: float = field(default=72.178, metadata={"doc": "integral gain", **GAIN})
    kd: float = field(default=-0.00278, metadata={"doc": "derivative gain", **GAIN})
    setpoint_weighting: Literal["set_point_i", "error"] = field(
        default="set_point_i",
        metadata={"doc": "set_point_i: P and D on the measurement (Ma & Hori Fig. 6)"},
    )


ControllerConfig = PidkConfig | FopiConfig | PiConfig | PidConfig


@dataclass(frozen=True)
class AntiWindupConfig:
    """What the integral state does while the command is limited."""

    method: Literal["back_calculation", "conditional", "none"] = field(
        default="back_calculation", metadata={"doc": "anti-windup scheme"}
    )
    tracking_gain: float | None = field(
        default=None,
        metadata={
            "doc": "back-calculation gain Kt; null = 1/d0, d0 the integrating element's feedthrough (T for the integer integrator, T^alpha for GL s^-alpha): the excess goes in one step",
            "ge": 0,
            "le": 1e6,
        },
    )


@dataclass(frozen=True)
class LimitsConfig:
    """The daemon's own limits (the drive/emulator enforces its limit again)."""

    command_mode: Literal["torque", "voltage"] = field(
        default="torque", metadata={"doc": "COMMAND mode: torque (Nm) or voltage (the rig's unit)"}
    )
    output_max: float = field(
        default=3.84,
        metadata={"doc": "upper command limit (Nm or the rig's unit)", "gt": 0, "le": MAX_COMMAND},
    )
    output_min: float | None = field(
        default=None,
        metadata={
            "doc": "lower command limit; null = -output_max",
            "ge": -MAX_COMMAND,
            "le": MAX_COMMAND,
        },
    )
    rate_limit_per_s: float | None = field(
        default=None,
        metadata={"doc": "max command change per second; null = none", "gt": 0, "le": 1e9},
    )
    anti_windup: AntiWindupConfig = field(default_factory=AntiWindupConfig)
    speed_max_rad_s: float | None = field(
        default=None,
        metadata={
            "doc": "the largest |setpoint| accepted (config steps, `hil ctl setpoint`/`profile`); null = no limit",
            "unit": "rad/s",
            "gt": 0,
            "le": MAX_SPEED_RAD_S,
        },
    )
    speed_trip_rad_s: float | None = field(
        default=None,
        metadata={
            "doc": "FAULT when |measured speed| exceeds this; null = off",
            "unit": "rad/s",
            "gt": 0,
            "le": MAX_SPEED_RAD_S,
        },
    )
    following_error_rad_s: float | None = field(
        default=None,
        metadata={
            "doc": "FAULT when |setpoint - speed| exceeds this for following_error_s; null = off",
            "unit": "rad/s",
            "gt": 0,
            "le": MAX_SPEED_RAD_S,
        },
    )
    following_error_s: float = field(
        default=0.5,
        metadata={"doc": "how long the following error may last", "unit": "s", "gt": 0, "le": 3600},
    )
    stall_s: float | None = field(
        default=None,
        metadata={
            "doc": "FAULT when the command stays limited (saturated) longer than this: a stall; null = off",
            "unit": "s",
            "gt": 0,
            "le": 3600,
        },
    )

    def __post_init__(self) -> None:
        vmax, trip = self.speed_max_rad_s, self.speed_trip_rad_s
        if vmax is not None and trip is not None and trip < vmax:
            raise ConfigError(
                "speed_trip_rad_s",
                trip,
                f"must be >= speed_max_rad_s ({vmax:g}): a setpoint allowed would trip",
            )
        if self.output_min is not None and self.output_min >= self.output_max:
            raise ConfigError(
                "output_min", self.output_min, f"must be < output_max ({self.output_max})"
            )

    @property
    def lower(self) -> float:
        return -self.output_max if self.output_min is None else self.output_min


@dataclass(frozen=True)
class SetpointConfig:
    """Speed setpoint profile: piecewise-constant steps, optionally rate-limited."""

    unit: Literal["rad_s"] = field(default="rad_s", metadata={"doc": "setpoint unit (motor speed)"})
    steps: tuple[tuple[float, float], ...] = field(
        default=((0.0, 50.0),),
        metadata={
            "doc": f"[[t_s, value], ...], t_s ascending from 0, at most {MAX_DURATION_S} s; |value| <= {MAX_SPEED_RAD_S:g} rad/s",
            "max_items": 100_000,
        },
    )
    ramp_rate_per_s: float | None = field(
        default=None,
        metadata={"doc": "setpoint slew limit; null = steps", "gt": 0, "le": 1e9},
    )
    offset_pct: float = field(
        default=0.0,
        metadata={
            "doc": "reference offset added to the setpoint (Dulf used 4.1)",
            "unit": "%",
            "ge": -50,
            "le": 50,
        },
    )

    def __post_init__(self) -> None:
        if not self.steps:
            raise ConfigError("steps", [], "needs at least one [t_s, value] pair")
        for i, (t, v) in enumerate(self.steps):
            if not (0 <= t <= MAX_DURATION_S and abs(v) <= MAX_SPEED_RAD_S):
                raise ConfigError(
                    f"steps[{i}]",
                    [t, v],
                    f"needs 0 <= t_s <= {MAX_DURATION_S} s and |value| <= {MAX_SPEED_RAD_S:g} rad/s",
                )
        times = [t for t, _ in self.steps]
        if times[0] != 0.0:
            raise ConfigError(
                "steps[0]", list(self.steps[0]), "the first step must start at t_s = 0"
            )
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise ConfigError(
                    f"steps[{i}]", list(self.steps[i]), "t_s must be strictly ascending"
                )


@dataclass(frozen=True)
class LiveConfig:
    """The live view (`--live`): the log's records over the Foxglove WebSocket protocol."""

    host: str = field(
        default="127.0.0.1",
        metadata={
            "doc": "address the live view listens on (an IP address or localhost); anything but loopback serves the run, unauthenticated, to whoever can reach this host, so it is only ever set here, never by a flag",
            "max_length": 64,
        },
    )
    port: int = field(
        default=8765,
        metadata={
            "doc": "TCP port of the live view (`--live-port` overrides it)",
            "ge": 1,
            "le": 65535,
        },
    )
    rate_hz: float = field(
        default=50.0,
        metadata={
            "doc": "/hil/cycle and /plant/state are served at about this rate (every round(1 / (rate_hz * period_s))-th cycle, the same cycles on both); every /hil/events, /hil/config and /hil/stats record is served",
            "unit": "Hz",
            "gt": 0,
            "le": 100_000,
        },
    )

    def __post_init__(self) -> None:
        import ipaddress

        if self.host == "localhost":
            return
        try:
            ipaddress.ip_address(self.host)
        except ValueError:
            raise ConfigError(
                "host",
                self.host,
                "must be an IP address (e.g. 127.0.0.1, ::1, 0.0.0.0) or localhost",
            ) from None


@dataclass(frozen=True)
class LoggingConfig:
    """MCAP logging: one file per run under `dir`."""

    enabled: bool = field(default=True, metadata={"doc": "write an MCAP file for the run"})
    dir: str = field(
        default="logs",
        metadata={"doc": "output folder (relative to the working directory)", "max_length": 4096},
    )
    frames: bool = field(default=True, metadata={"doc": "log every CAN frame (/can/rx, /can/tx)"})
    queue_size: int = field(
        default=65536,
        metadata={
            "doc": "records queued for the writer before drops are counted (the queue is preallocated)",
            "ge": 16,
            "le": 1 << 20,
        },
    )
    flush_interval_s: float = field(
        default=0.5,
        metadata={"doc": "a chunk is flushed at least this often", "unit": "s", "gt": 0, "le": 10},
    )
    compression: Literal["zstd", "lz4", "none"] = field(
        default="zstd", metadata={"doc": "chunk compression"}
    )
    writer: Literal["process", "thread"] = field(
        default="process",
        metadata={
            "doc": "where serialisation and disk writes run: a separate process fed through shared memory (keeps the loop's GIL free), or a thread"
        },
    )
    rotate_bytes: int | None = field(
        default=None,
        metadata={
            "doc": "start the next log file (-partNNN) once the current one has this many bytes on disk (it ends at the next cycle boundary, at most a chunk later); null = no size limit",
            "unit": "bytes",
            "ge": 1 << 20,
            "le": 1 << 50,
        },
    )
    rotate_s: float | None = field(
        default=None,
        metadata={
            "doc": "start the next log file (-partNNN) after this many seconds of writing the current one; null = no time limit",
            "unit": "s",
            "ge": 1,
            "le": 1e7,
        },
    )
    live: LiveConfig = field(default_factory=LiveConfig)


@dataclass(frozen=True)
class OperationConfig:
    """How the daemon is operated: the stop ramp, the rig's liveness, the control socket."""

    stop_ramp_rad_s2: float = field(
        default=500.0,
        metadata={
            "doc": "stopping: the speed setpoint ramps to zero at this rate under closed-loop control",
            "unit": "rad/s^2",
            "gt": 0,
            "le": 1e7,
        },
    )
    stop_hold_s: float = field(
        default=0.05,
        metadata={
            "doc": "stopping: the zero setpoint is held this long before mode 0",
            "unit": "s",
            "ge": 0,
            "le": 60,
        },
    )
    rig_heartbeat_timeout_s: float | None = field(
        default=0.5,
        metadata={
            "doc": "FAULT when armed or running and no rig HEARTBEAT came for this long; ready needs one; null = not checked",
            "unit": "s",
            "gt": 0,
            "le": 60,
        },
    )
    ctl_socket: str | None = field(
        default=None,
        metadata={
            "doc": "control socket path for `hil ctl` (--ctl-socket overrides); null = none unless asked",
            "max_length": 107,
        },
    )
    ctl_group: str | None = field(
        default=None,
        metadata={
            "doc": "group allowed on the control socket (mode 0660); null = the owner only (0600)",
            "max_length": 64,
        },
    )


# ---- the CiA 402 rig profile (rig.profile: cia402) ---------------------------------------


@dataclass(frozen=True)
class Cia402Config:
    """The CiA 402 drive of ``rig.profile: cia402`` (docs/cia402.md): CANopen node, objects."""

    node_id: int = field(
        default=1, metadata={"doc": "the drive's CANopen node id", "ge": 1, "le": 127}
    )
    eds: str | None = field(
        default=None,
        metadata={
            "doc": "the drive's EDS/DCF file; null: the standard CiA 402 object list shipped in the package (plant_emulator/cia402.eds)",
            "max_length": 4096,
        },
    )
    rated_torque_nm: float | None = field(
        default=None,
        metadata={
            "doc": "the torque that 1000 per mille of target torque 0x6071 is; null: read from the drive's motor rated torque 0x6076 by SDO (a value here is used instead, and a drive that disagrees by more than 1 % is a warning)",
            "unit": "Nm",
            "gt": 0,
            "le": MAX_COMMAND,
        },
    )
    polarity: Literal["normal", "reversed"] = field(
        default="normal",
        metadata={
            "doc": "written to polarity 0x607E: normal 0x00, reversed 0xC0 (position and velocity polarity bits)"
        },
    )
    quick_stop_option_code: int = field(
        default=2,
        metadata={
            "doc": "written to 0x605A: what quick stop (a daemon FAULT while enabled) does; 0-4 end in switch on disabled, 5-8 stay in quick stop active",
            "ge": 0,
            "le": 8,
        },
    )
    heartbeat_ms: int = field(
        default=100,
        metadata={
            "doc": "the drive's producer heartbeat time written to 0x1017; the daemon consumes it with operation.rig_heartbeat_timeout_s, which must be longer",
            "unit": "ms",
            "ge": 1,
            "le": 10_000,
        },
    )
    sdo_timeout_s: float = field(
        default=0.5,
        metadata={
            "doc": "start-up: how long one SDO answer is awaited",
            "unit": "s",
            "gt": 0,
            "le": 10,
        },
    )


def check_cia402(cfg: ExperimentConfig) -> None:
    """What ``rig.profile: cia402`` needs of the rest: torque, a 32-bit counter, a heartbeat
    timeout longer than the drive's heartbeat period."""
    if cfg.rig.profile != "cia402":
        return
    allowed = "the cia402 profile is cyclic synchronous torque only (CiA 402 has no voltage mode: keep rig.profile hilrig)"
    if cfg.limits.command_mode != "torque":
        raise ConfigError("limits.command_mode", cfg.limits.command_mode, allowed)
    if hasattr(cfg.rig.model, "input_unit"):
        raise ConfigError(
            "rig.model.type", cfg.rig.model.type, f"is a voltage-input model: {allowed}"
        )
    if cfg.encoder.counter_bits != 32:
        raise ConfigError(
            "encoder.counter_bits",
            cfg.encoder.counter_bits,
            "must be 32 with rig.profile cia402 (position actual value 0x6064 is INTEGER32)",
        )
    timeout = cfg.operation.rig_heartbeat_timeout_s
    if timeout is not None and timeout * 1000 <= cfg.cia402.heartbeat_ms:
        raise ConfigError(
            "operation.rig_heartbeat_timeout_s",
            timeout,
            f"must be longer than the drive's heartbeat, cia402.heartbeat_ms = {cfg.cia402.heartbeat_ms}",
        )


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment, fully resolved."""

    schema_version: int = field(
        default=SCHEMA_VERSION,
        metadata={
            "doc": f"config format version (only {SCHEMA_VERSION})",
            "ge": SCHEMA_VERSION,
            "le": SCHEMA_VERSION,
        },
    )
    name: str = field(
        default="experiment",
        metadata={
            "doc": "used in log file names",
            "max_length": 64,
            "pattern": NAME_PATTERN,
            "pattern_doc": "1-64 of A-Z a-z 0-9 . _ -, starting with a letter or digit",
        },
    )
    description: str = field(default="", metadata={"doc": "free text", "max_length": 2000})
    duration_s: float = field(
        default=2.0,
        metadata={
            "doc": f"run length; also at most {MAX_CYCLES:.0e} cycles of period_s (the run keeps ~40 B per cycle in memory)",
            "unit": "s",
            "gt": 0,
            "le": MAX_DURATION_S,
        },
    )
    bus: BusConfig = field(default_factory=BusConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    controller: ControllerConfig = field(
        default_factory=PidkConfig, metadata={"doc": "control law, by `type`"}
    )
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    encoder: EncoderParams = field(default_factory=EncoderParams)
    setpoint: SetpointConfig = field(default_factory=SetpointConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    operation: OperationConfig = field(default_factory=OperationConfig)
    cia402: Cia402Config = field(default_factory=Cia402Config)

    def __post_init__(self) -> None:
        vmax = self.limits.speed_max_rad_s
        if vmax is not None:
            for i, (_, v) in enumerate(self.setpoint.steps):
                if abs(v) > vmax:
                    raise ConfigError(
                        f"setpoint.steps[{i}]", v, f"is beyond limits.speed_max_rad_s = {vmax:g}"
                    )
        t = self.timing
        check_command_delay(t.cycle_mode, t.plant_clock, t.computation_delay_s)  # the rig's rule
        check_cycles(self.duration_s, t.period_s, "duration_s")
        check_cia402(self)

    @property
    def command_delay_s(self) -> float:
        """d: when COMMAND(n) acts after t_n in lockstep."""
        t = self.timing
        if t.computation_delay_s is not None:
            return t.computation_delay_s
        return t.period_s


def parse_config(data: object, source: str = "<config>") -> ExperimentConfig:
    """Validate an already-loaded mapping; errors carry ``source`` as the file name."""
    try:
        return from_mapping(ExperimentConfig, data)
    except ConfigError as exc:
        raise exc.with_file(source) from None
    except RecursionError:
        raise ConfigError("", "<data>", "is nested too deeply", source) from None


#: the largest config file read (a shipped one is ~2 KB); at most this + 1 bytes are read
MAX_FILE_BYTES = 1 << 20
#: YAML nodes a file may expand to, an alias counting as its whole target: the "billion
#: laughs" (nine levels of nine aliases, 9^9 items) stops here; a shipped config has ~100
#: nodes and no alias; 30 000 setpoint steps fit. PyYAML composes ~30 000 nodes a second.
MAX_YAML_NODES = 100_000
#: nesting of YAML collections (a config is 4 deep); PyYAML's composer recurses per level
MAX_YAML_DEPTH = 32


class _YamlLimit(Exception):
    def __init__(self, message: str, mark: yaml.Mark | None):
        super().__init__(message)
        self.mark = mark


class BoundedSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses what no config needs: more than
    :data:`MAX_YAML_NODES` nodes once aliases are expanded, nesting beyond
    :data:`MAX_YAML_DEPTH`, and a key repeated in one mapping (the last would win)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._nodes = 0
        self._depth = 0
        self._sizes: dict[int, int] = {}

    def _count(self, n: int, mark) -> None:
        self._nodes += n
        if self._nodes > MAX_YAML_NODES:
            raise _YamlLimit(
                f"expands to more than {MAX_YAML_NODES} YAML nodes (aliases counted as what they "
                "repeat: an alias bomb?)",
                mark,
            )

    def _size(self, node: yaml.Node) -> int:
        """Nodes in ``node`` with its aliases expanded (memoised: shared nodes once each)."""
        size = self._sizes.get(id(node))
        if size is None:
            if isinstance(node, yaml.SequenceNode):
                size = 1 + sum(self._size(v) for v in node.value)
            elif isinstance(node, yaml.MappingNode):
                size = 1 + sum(self._size(k) + self._size(v) for k, v in node.value)
            else:
                size = 1
            self._sizes[id(node)] = min(size, MAX_YAML_NODES + 1)
        return size

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            node = super().compose_node(parent, index)
            self._count(self._size(node), mark)
            return node
        mark = self.peek_event().start_mark
        self._count(1, mark)
        self._depth += 1
        if self._depth > MAX_YAML_DEPTH:
            raise _YamlLimit(f"nests collections more than {MAX_YAML_DEPTH} deep", mark)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        self._sizes[id(node)] = 1 if isinstance(node, yaml.ScalarNode) else self._size(node)
        return node


def _check_duplicates(node: yaml.Node, path: str, seen: set[int]) -> None:
    """A ConfigError for a key that appears twice in one mapping, naming both lines."""
    if id(node) in seen:
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict[object, yaml.Node] = {}
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = (key_node.tag, key_node.value)
                name = key_text(key_node.value)
                sub = f"{path}.{name}" if path else name
                if key in first:
                    line1 = first[key].start_mark.line + 1
                    line2 = key_node.start_mark.line + 1
                    raise ConfigError(
                        sub,
                        key_node.value,
                        f"duplicate key: on line {line1} and again on line {line2} "
                        "(YAML would keep the last silently; keep one)",
                    )
                first[key] = key_node
            else:
                sub = path
            _check_duplicates(value_node, sub, seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_duplicates(item, f"{path}[{i}]", seen)


def _read_bounded(path: Path) -> str:
    """The file's text: at most :data:`MAX_FILE_BYTES` (so /dev/zero or a pipe cannot fill
    memory), UTF-8."""
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError("", str(path), f"cannot read the file ({exc.strerror})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(
            "",
            "<file>",
            f"is larger than {MAX_FILE_BYTES >> 20} MiB, the limit for a config file",
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            "",
            "<file>",
            f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})",
        ) from None


def load_yaml(text: str) -> object:
    """``yaml.safe_load`` with the :class:`BoundedSafeLoader` limits and duplicate keys refused;
    every failure is a :class:`ConfigError` (no file name: the caller adds it)."""
    loader = None
    try:
        loader = BoundedSafeLoader(text)  # the reader refuses control characters here
        node = loader.get_single_node()
        if node is None:
            return None
        _check_duplicates(node, "", set())
        return loader.construct_document(node)
    except ConfigError:
        raise
    except (yaml.YAMLError, _YamlLimit) as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        what = "is refused" if isinstance(exc, _YamlLimit) else "is not valid YAML"
        raise ConfigError("", "<yaml>", f"{what} at {where}: {problem}"[:300]) from None
    except (ValueError, OverflowError, RecursionError, MemoryError) as exc:
        # e.g. an integer beyond sys.get_int_max_str_digits() (4300 digits)
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(
            "", "<yaml>", f"cannot be loaded: {type(exc).__name__}: {detail[:120]}"
        ) from None
    finally:
        if loader is not None:
            loader.dispose()


def shipped_config_path(name: str | Path) -> Path:
    """``name`` itself when it exists; else a bare shipped name (``dulf_dc_motor`` or
    ``dulf_dc_motor.yaml``, no folder) is the shipped config of that name; else ``name``
    (whose read then fails, naming it). A local file always wins over a shipped one."""
    path = Path(name)
    if path.exists() or path.parent != Path("."):
        return path
    shipped = CONFIG_DIR / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    return shipped if shipped.is_file() else path


def load_config(path: str | Path) -> ExperimentConfig:
    """Load and validate one YAML experiment file (bounded: see :func:`load_yaml`); a bare
    shipped name with no such local file is the shipped config (:func:`shipped_config_path`)."""
    path = shipped_config_path(path)
    try:
        data = load_yaml(_read_bounded(path))
    except ConfigError as exc:
        raise exc.with_file(str(path)) from None
    return parse_config(data, str(path))


def config_to_dict(cfg: ExperimentConfig) -> dict:
    """The resolved config as plain data (round-trips through :func:`parse_config`)."""
    return to_plain(cfg)
