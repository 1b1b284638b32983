"""A log read back as numpy arrays by cycle (``seq``), the true plant state merged by seq.

One :class:`RunData` per file: the per-cycle fields of ``/hil/cycle`` the report plots, the
emulator's ``/plant/state`` (from the file, or from a separate state log such as
``hil emulate --state-log``) aligned to the same cycles, the command limits of every
``/hil/config`` revision from the seq where it applies, the setpoint steps, and the state
changes and warnings. A missing field is NaN ("no value"), never a guess. The time axis is
the cycle's ``plant_time_s`` (the time the loop and the step metrics use), else the log time
from the run's first message.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.mcapio.topics import CONFIG, CYCLE, EVENTS, PLANT_STATE
from hil.replay import fastread
from hil.replay.window import Window, open_run

#: /hil/cycle fields read as floats (bools as 0/1); a missing key is NaN
CYCLE_FIELDS = (
    "plant_time_s",
    "speed_rad_s",
    "setpoint_rad_s",
    "error_rad_s",
    "command_raw",
    "command_applied",
    "saturated",
    "lateness_us",
    "cycle_us",
)
#: the topics the report reads
REPORT_TOPICS = (CYCLE, PLANT_STATE, CONFIG, EVENTS)
#: /plant/state fields merged by seq
PLANT_FIELDS = ("motor_speed_rad_s", "load_speed_rad_s")
#: SYNC carries seq mod 2^16 (drivers/rig.dbc): an emulator's state records wrap there
SYNC_SEQ_MODULUS = 1 << 16
#: foxglove.Log levels at and above which an event is marked on the time plots
WARNING_LEVEL = 3
#: a state log beside FILE.mcap that the report picks up without --plant
PLANT_SUFFIX = ".plant.mcap"
#: the supervisor's state-change event (hil/daemon/cycle.py)
STATE_EVENT = re.compile(r"state (\S+) -> (\S+?):?(?:\s|$)")

UNITS = {"torque": "Nm", "voltage": "V"}


@dataclass
class RunData:
    """One log's cycles as arrays (index i is the i-th cycle record read, in seq order)."""

    label: str
    path: Path
    seq: np.ndarray
    cycle: dict[str, np.ndarray]
    plant: dict[str, np.ndarray] = field(default_factory=dict)  # aligned to seq; NaN: missing
    output_min: np.ndarray | None = None  # the limit in force at each cycle
    output_max: np.ndarray | None = None
    command_unit: str = "Nm"
    steps: list[tuple[float, float]] = field(default_factory=list)
    transitions: list[tuple[float, str]] = field(default_factory=list)  # (t_s, "a -> b")
    notes: list[tuple[float, str]] = field(default_factory=list)  # warnings, stop: (t_s, text)
    time_base: str = ""
    plant_source: str = ""  # where the true plant state came from ("" : none)

    @property
    def t_s(self) -> np.ndarray:
        return self.cycle["plant_time_s"]

    @property
    def has_plant(self) -> bool:
        return "motor_speed_rad_s" in self.plant and bool(
            np.isfinite(self.plant["motor_speed_rad_s"]).any()
        )


def _num(v) -> float:
    """A record value as a float: bools as 0/1, missing or non-numeric as NaN."""
    if isinstance(v, bool):
        return 1.0 if v else 0.0
    if isinstance(v, int | float):
        return float(v)
    return math.nan


def _floats(values: list) -> np.ndarray:
    """Raw record values as float64: None (missing) is NaN, bools 0/1; anything else that
    is not a number (a string where a number belongs) is NaN too."""
    try:
        return np.array(values, dtype=np.float64)  # None -> nan, True -> 1.0
    except (TypeError, ValueError):
        return np.array([_num(v) for v in values], dtype=np.float64)


class _Collector:
    """Accumulates the topics the report needs while the log is read once."""

    def __init__(self) -> None:
        self.seq: list[int] = []
        self.cols: dict[str, list[float]] = {k: [] for k in CYCLE_FIELDS}
        self.log_t: list[int] = []
        self.states: list[tuple[int, str]] = []  # (index, state) where the state changed
        self.plant_seq: list[int] = []
        self.plant_cols: dict[str, list[float]] = {k: [] for k in PLANT_FIELDS}
        self.configs: list[dict] = []
        self.events: list[tuple[int, int, str]] = []  # (log ns, level, message)
        self.t0_ns: int | None = None
        self._cols = list(self.cols.items())

    def add(self, topic: str, log_time_ns: int, rec: dict) -> None:
        """One decoded record; values are kept raw (None: missing) and made floats once."""
        if self.t0_ns is None:
            self.t0_ns = log_time_ns
        if topic == CYCLE:
            self._cycle(log_time_ns, rec)
        elif topic == PLANT_STATE:
            self.plant(rec)
        elif topic == EVENTS:
            self.events.append((log_time_ns, int(rec.get("level", 0)), str(rec.get("message"))))

    def _cycle(self, log_time_ns: int, rec: dict) -> None:
        seq = rec.get("seq")
        if not isinstance(seq, int):
            return
        self.seq.append(seq)
        self.log_t.append(log_time_ns)
        get = rec.get
        for k, col in self._cols:
            col.append(get(k))
        state = rec.get("state")
        if isinstance(state, str) and (not self.states or self.states[-1][1] != state):
            self.states.append((len(self.seq) - 1, state))

    def plant(self, rec: dict) -> None:
        seq = rec.get("seq")
        if not isinstance(seq, int):
            return
        self.plant_seq.append(seq)
        for k, col in self.plant_cols.items():
            col.append(rec.get(k))


def unwrap_seq(plant_seq: np.ndarray, cycle_seq: np.ndarray) -> np.ndarray:
    """Plant-state seqs taken mod 2^16 (the SYNC frame's field) back onto the cycles' seqs.

    Untouched when the cycles never pass 2^16; otherwise each wrap adds 2^16, starting
    from the wrap count of the first cycle read."""
    if plant_seq.size == 0 or cycle_seq.size == 0 or cycle_seq.max() < SYNC_SEQ_MODULUS:
        return plant_seq
    if plant_seq.max() >= SYNC_SEQ_MODULUS:
        return plant_seq  # already full seqs
    m = SYNC_SEQ_MODULUS
    wraps = np.concatenate(([0], np.cumsum(np.diff(plant_seq) < -m // 2)))
    base = (int(cycle_seq[0]) // m) * m
    if plant_seq[0] > int(cycle_seq[0]) % m + m // 2:  # the state log began before the wrap
        base -= m
    return plant_seq + base + wraps * m


def merge_by_seq(seq: np.ndarray, other_seq: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (keyed by ``other_seq``) at each of ``seq``; NaN where none; the last of a
    repeated seq wins."""
    out = np.full(seq.shape, np.nan)
    if other_seq.size == 0:
        return out
    order = np.argsort(other_seq, kind="stable")
    s, v = other_seq[order], values[order]
    last = np.r_[s[1:] != s[:-1], True]  # the last of each run of equal seqs
    s, v = s[last], v[last]
    idx = np.searchsorted(s, seq)
    ok = idx < s.size
    ok[ok] &= s[idx[ok]] == seq[ok]
    out[ok] = v[idx[ok]]
    return out


def _limits(configs: list[dict], seq: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """The command limits in force at each cycle, from each config revision's seq on."""
    lo = np.full(seq.shape, np.nan)
    hi = np.full(seq.shape, np.nan)
    unit = ""
    for rec in sorted(configs, key=lambda r: (r.get("seq", 0), r.get("revision", 0))):
        limits = (rec.get("config") or {}).get("limits") or {}
        top = _num(limits.get("output_max"))
        bottom = limits.get("output_min")
        bottom = -top if bottom is None else _num(bottom)
        at = seq >= int(rec.get("seq", 0) or 0)
        hi[at], lo[at] = top, bottom
        unit = UNITS.get(str(limits.get("command_mode")), unit)
    return lo, hi, unit or "command unit"


def _steps(configs: list[dict]) -> list[tuple[float, float]]:
    """The setpoint steps of the first config revision (what ``hil sim`` measured)."""
    from hil.mcapio.schemas import config_from_log  # the logged form: pairs as objects

    for rec in sorted(configs, key=lambda r: r.get("revision", 0)):
        steps = (config_from_log(rec.get("config") or {}).get("setpoint") or {}).get("steps")
        if steps:
            return [(float(t), float(v)) for t, v in steps]
    return []


def _read_plant(path: Path) -> _Collector:
    """A separate state log, whole: merging by seq keeps only the cycles read."""
    c = _Collector()
    for _, _, data in fastread.messages(open_run(path), [PLANT_STATE]):
        c.plant(fastread.decode(data))
    return c


def time_base(metadata: dict[str, dict[str, str]]) -> str:
    """The file's stated time base ("simulated" or "wall"), from whichever metadata record
    carries a ``time_base`` key; "" for a log that states none (older files)."""
    for record in metadata.values():
        if record.get("time_base"):
            return str(record["time_base"])
    return ""


def plant_log_beside(path: Path) -> Path | None:
    """``FILE.plant.mcap`` beside ``FILE.mcap``, when it exists."""
    cand = path.with_name(path.name.removesuffix(".mcap") + PLANT_SUFFIX)
    return cand if cand.is_file() and cand != path else None


def load_run(
    path: str | Path, window: Window | None = None, *, plant_log: str | Path | None = None
) -> RunData:
    """Read ``path`` (a rotated set as one run) inside ``window`` into a :class:`RunData`."""
    path = Path(path)
    window = window or Window()
    reader = open_run(path)
    lo, hi = (None, None) if window.is_all else window.resolve(reader)
    topics = [t for t in REPORT_TOPICS if window.topics is None or t in window.topics]
    c = _Collector()
    for topic, t_ns, data in fastread.messages(reader, [*topics, CONFIG]):
        if topic == CONFIG:  # every revision, inside the window or before it: they apply by seq
            c.configs.append(fastread.decode(data))
        elif (lo is None or t_ns >= lo) and (hi is None or t_ns <= hi):  # as Window.messages
            c.add(topic, t_ns, fastread.decode(data))
    return _assemble(path, reader, c, plant_log)


def _assemble(path: Path, reader, c: _Collector, plant_log) -> RunData:
    seq = np.asarray(c.seq, dtype=np.int64)
    cycle = {k: _floats(v) for k, v in c.cols.items()}
    t0 = c.t0_ns or 0
    log_t = (np.asarray(c.log_t, dtype=np.float64) - t0) * 1e-9
    if not np.isfinite(cycle["plant_time_s"]).any():
        cycle["plant_time_s"] = log_t
    t = cycle["plant_time_s"]
    run = RunData(path.name.removesuffix(".mcap"), path, seq, cycle)
    run.output_min, run.output_max, run.command_unit = _limits(c.configs, seq)
    run.steps = _steps(c.configs)
    first_log_t = c.log_t[0] if c.log_t else t0
    offset = float(t[0]) if t.size else 0.0  # event log times onto the cycles' time axis
    for ns, level, message in c.events:
        at = offset + (ns - first_log_t) * 1e-9
        hit = STATE_EVENT.match(message)
        if hit:
            run.transitions.append((at, f"{hit[1]} -> {hit[2]}"))
        elif level >= WARNING_LEVEL or message.startswith("stop"):
            run.notes.append((at, message))
    if not run.transitions:  # no events read: the cycles' own state field
        run.transitions = [
            (float(t[i]), f"{a} -> {b}")
            for (_, a), (i, b) in zip(c.states, c.states[1:], strict=False)
        ]
    run.time_base = time_base(reader.metadata())
    source = Path(plant_log) if plant_log else (None if c.plant_seq else plant_log_beside(path))
    if source is not None:
        c = _read_plant(source)
    if c.plant_seq:
        pseq = unwrap_seq(np.asarray(c.plant_seq, dtype=np.int64), seq)
        for k, v in c.plant_cols.items():
            run.plant[k] = merge_by_seq(seq, pseq, _floats(v))
        run.plant_source = str(source) if source is not None else "in the file"
    return run


def step_rows(run: RunData, speed: np.ndarray | None = None) -> list[dict]:
    """hil.metrics.step_summaries of the run's measured speed (or ``speed``) per step."""
    from hil.metrics import step_summaries

    y = run.cycle["speed_rad_s"] if speed is None else speed
    sat = np.nan_to_num(run.cycle["saturated"]).astype(np.int8)
    return step_summaries(
        np.ascontiguousarray(run.t_s), np.ascontiguousarray(y, dtype=np.float64), sat, run.steps
    )
