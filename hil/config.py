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
from hil.schema import ConfigError, from_mapping, to_plain
from plant_emulator.delay import check_command_delay
from plant_emulator.params import RigConfig

SCHEMA_VERSION = 1
#: the shipped configs: package ``hil_configs`` (top-level ``configs/``, mapped in pyproject.toml)
CONFIG_DIR = Path(files("hil_configs"))  # a real folder: setuptools installs unpacked
DEFAULT_CONFIG = CONFIG_DIR / "ma_hori_stable.yaml"


@dataclass(frozen=True)
class BusConfig:
    """A python-can bus, chosen the python-can way; CLI -i/-c/-b override these."""

    interface: str | None = field(
        default=None,
        metadata={
            "doc": "python-can interface (socketcan, virtual, pcan, kvaser...); null: python-can config/CAN_INTERFACE"
        },
    )
    channel: str | None = field(
        default=None,
        metadata={"doc": "channel, e.g. can0 or vcan0; null: python-can config/CAN_CHANNEL"},
    )
    bitrate: int = field(
        default=1_000_000,
        metadata={"doc": "nominal bitrate, used for the bus-load check", "unit": "bit/s", "gt": 0},
    )
    context: str | None = field(
        default=None, metadata={"doc": "python-can config file section to use"}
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
            "doc": "socket receive buffer (SO_RCVBUFFORCE where allowed)",
            "unit": "B",
            "gt": 0,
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
        default=None, metadata={"doc": "CPUs the loop may run on"}
    )
    lock_memory: bool = field(default=False, metadata={"doc": "mlockall() at start"})
    timer_slack_ns: int = field(
        default=1000,
        metadata={"doc": "PR_SET_TIMERSLACK for the loop thread", "unit": "ns", "ge": 1},
    )
    gil_switch_interval_s: float = field(
        default=0.0001,
        metadata={"doc": "sys.setswitchinterval for the daemon", "unit": "s", "gt": 0},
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
        },
    )
    max_missed_cycles: int = field(
        default=10,
        metadata={
            "doc": "consecutive missing/late ENCODER frames before mode 0 and FAULT",
            "ge": 1,
        },
    )
    lockstep_abort_s: float = field(
        default=2.0,
        metadata={
            "doc": "lockstep: wall-clock wait for ENCODER before faulting",
            "unit": "s",
            "gt": 0,
        },
    )
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)


@dataclass(frozen=True)
class PidkConfig:
    """Ma & Hori set-point-I PID^k: I on the error, P and D^k on the measured speed."""

    type: Literal["pidk"] = "pidk"
    kp: float = field(default=0.9754, metadata={"doc": "proportional gain on the measured speed"})
    ki: float = field(default=72.178, metadata={"doc": "integral gain on the error"})
    kd: float = field(default=-0.00278, metadata={"doc": "gain of D^k on the measured speed"})
    k: float = field(default=1.0, metadata={"doc": "derivative order k", "gt": 0, "le": 2})
    memory_length: int | None = field(
        default=100,
        metadata={
            "doc": "GL memory L/T in samples; null = full memory (short_memory_gl: O(n) per step, grows; constant_cost: fitted to 1e8 samples)",
            "ge": 1,
        },
    )
    realisation: Literal["short_memory_gl", "constant_cost"] = field(
        default="short_memory_gl", metadata={"doc": "how D^k is computed"}
    )


@dataclass(frozen=True)
class FopiConfig:
    """Dulf et al. FO-PI: C(s) = Kp + Ki / s^alpha."""

    type: Literal["fopi"] = "fopi"
    kp: float = field(default=0.0016004, metadata={"doc": "proportional gain"})
    ki: float = field(default=0.044671, metadata={"doc": "fractional integral gain"})
    alpha: float = field(default=0.95, metadata={"doc": "integral order alpha", "gt": 0, "lt": 2})
    realisation: Literal["crone1", "oustaloup", "gl", "constant_cost"] = field(
        default="crone1", metadata={"doc": "how s^-alpha (or s^(1-alpha) when split) is realised"}
    )
    split: bool = field(
        default=True,
        metadata={"doc": "Ki s^(1-alpha) then a true integrator (keeps zero steady-state error)"},
    )
    approx_order: int = field(
        default=2, metadata={"doc": "crone1: zero/pole pairs; oustaloup: N (2N+1 pairs)", "ge": 1}
    )
    band_rad_s: tuple[float, float] = field(
        default=(0.3, 30.0), metadata={"doc": "approximation band [wb, wh]", "unit": "rad/s"}
    )
    discretisation: Literal["tustin", "zoh"] = field(
        default="tustin", metadata={"doc": "discretisation of the rational approximant"}
    )
    prewarp_rad_s: float | None = field(
        default=None, metadata={"doc": "Tustin prewarp frequency, null = none", "gt": 0}
    )
    memory_length: int | None = field(
        default=10000, metadata={"doc": "gl/constant_cost memory L/T; null = full", "ge": 1}
    )

    def __post_init__(self) -> None:
        wb, wh = self.band_rad_s
        if not 0 < wb < wh:
            raise ConfigError("band_rad_s", list(self.band_rad_s), "needs 0 < wb < wh")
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
    kp: float = field(default=0.0, metadata={"doc": "proportional gain"})
    ki: float = field(default=1.0 / 23.377, metadata={"doc": "integral gain"})


@dataclass(frozen=True)
class PidConfig:
    """Integer PID through the same interface (CDM gains by default)."""

    type: Literal["pid"] = "pid"
    kp: float = field(default=0.9754, metadata={"doc": "proportional gain"})
    ki: float = field(default=72.178, metadata={"doc": "integral gain"})
    kd: float = field(default=-0.00278, metadata={"doc": "derivative gain"})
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
        },
    )


@dataclass(frozen=True)
class LimitsConfig:
    """The daemon's own limits (the drive/emulator enforces its limit again)."""

    command_mode: Literal["torque", "voltage"] = field(
        default="torque", metadata={"doc": "COMMAND mode: torque (Nm) or voltage (the rig's unit)"}
    )
    output_max: float = field(default=3.84, metadata={"doc": "upper command limit", "gt": 0})
    output_min: float | None = field(
        default=None, metadata={"doc": "lower command limit; null = -output_max"}
    )
    rate_limit_per_s: float | None = field(
        default=None, metadata={"doc": "max command change per second; null = none", "gt": 0}
    )
    anti_windup: AntiWindupConfig = field(default_factory=AntiWindupConfig)

    def __post_init__(self) -> None:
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
        default=((0.0, 50.0),), metadata={"doc": "[[t_s, value], ...], t_s ascending from 0"}
    )
    ramp_rate_per_s: float | None = field(
        default=None, metadata={"doc": "setpoint slew limit; null = steps", "gt": 0}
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
class LoggingConfig:
    """MCAP logging: one file per run under `dir`."""

    enabled: bool = field(default=True, metadata={"doc": "write an MCAP file for the run"})
    dir: str = field(
        default="logs", metadata={"doc": "output folder (relative to the working directory)"}
    )
    frames: bool = field(default=True, metadata={"doc": "log every CAN frame (/can/rx, /can/tx)"})
    queue_size: int = field(
        default=65536,
        metadata={"doc": "records queued for the writer before drops are counted", "ge": 16},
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
    name: str = field(default="experiment", metadata={"doc": "used in log file names"})
    description: str = field(default="", metadata={"doc": "free text"})
    duration_s: float = field(default=2.0, metadata={"doc": "run length", "unit": "s", "gt": 0})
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

    def __post_init__(self) -> None:
        t = self.timing
        check_command_delay(t.cycle_mode, t.plant_clock, t.computation_delay_s)  # the rig's rule
        if self.name and any(c in self.name for c in "/\\\0"):
            raise ConfigError("name", self.name, "must not contain path separators")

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


def load_config(path: str | Path) -> ExperimentConfig:
    """Load and validate one YAML experiment file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(
            "", str(path), f"cannot read the file ({exc.strerror})", str(path)
        ) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
        raise ConfigError(
            "", "<yaml>", f"is not valid YAML at {where}: {getattr(exc, 'problem', exc)}", str(path)
        ) from None
    return parse_config(data, str(path))


def config_to_dict(cfg: ExperimentConfig) -> dict:
    """The resolved config as plain data (round-trips through :func:`parse_config`)."""
    return to_plain(cfg)
