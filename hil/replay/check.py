"""`hil replay --check`: the logged controller re-run on the logged measurements, pure.

The supervisor (:mod:`hil.daemon.cycle`) steps the controller in a fixed way, and every
input it feeds it is in the cycle record: the speed (``speed_rad_s``, held when the
ENCODER was missing), the drive's saturation bit (``encoder_status`` bit 3), the setpoint
used (``setpoint_rad_s``: the profile's, or the stop ramp's) and the deadlines skipped
before the cycle. :func:`check_cycles` replays those rules on the records and compares
each cycle's ``command_applied``, ``command_raw`` and ``integrator_state`` with the
logged ones, bit for bit. The rules, as ``Supervisor.step`` keeps them:

- the controller runs only in ``running`` and ``stopping`` (``CONTROLLING``); elsewhere the
  record's command, raw output and integral are 0;
- entering ``running`` (arming, from rest or after a stop or a reset) resets it
  (``Supervisor._advance``); a stop only changes the setpoint (the ramp, logged);
- a cycle after ``skipped`` passed deadlines steps it ``skipped`` times on the sample held
  over the gap (the previous record's speed and saturation bit), then once on its own
  (``Supervisor._control``);
- a trip found after the step leaves the cycle in ``fault`` with the step's raw output and
  integral in the record (and command 0); a trip found before it leaves both 0;
- ``/hil/config`` revision k (k >= 1) took effect before cycle ``seq``'s step:
  ``controller.switch(law, limits)``, bumpless, as ``ControlLoop.apply_config`` does.

No I/O, no clock: records in, a :class:`CheckResult` out (:mod:`hil.commands.replay`
reads the file and prints it).
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

from hil.config import ExperimentConfig
from hil.control.base import Controller
from hil.daemon.controller_builder import build_controller, build_law, build_limits
from hil.daemon.cycle import CONTROLLING, RigStatus, State

#: the record fields compared, in the order a mismatch is reported
COMPARED = ("command_applied", "command_raw", "integrator_state")
_DRIVE_SATURATED = int(RigStatus.DRIVE_SATURATED)
_CONTROLLING = frozenset(str(s) for s in CONTROLLING)
_RUNNING, _FAULT = str(State.RUNNING), str(State.FAULT)
_F64 = struct.Struct("<d")
#: the loop's event for a run-time change (``ControlLoop.apply_config``)
_REVISION_EVENT = re.compile(r"config revision (\d+) at seq (\d+)")
#: a largest difference this small (relative, at least 1) is rounding, not a lost input
LAST_BITS = 1e-12
#: metadata keys (hil.mcapio.meta.run_metadata) whose difference can change the bits
MACHINE_KEYS = ("cpu", "blas", "numpy", "python", "python_implementation", "platform")


class CheckError(ValueError):
    """The log cannot be checked at all (no config, a revision without a seq)."""


@dataclass(frozen=True)
class Revision:
    """One /hil/config revision: the config in force from cycle ``seq`` on."""

    revision: int
    seq: int
    config: ExperimentConfig


@dataclass(frozen=True)
class Mismatch:
    """One compared field of one cycle that differs from the re-run."""

    seq: int
    field: str
    logged: float | None  #: None: the record has no value for it
    replayed: float

    @property
    def difference(self) -> float:
        if self.logged is None:
            return math.inf
        d = abs(self.logged - self.replayed)
        return math.inf if math.isnan(d) else d


@dataclass
class CheckResult:
    """What a check found; ``ok`` only when every compared value matched bit for bit."""

    compared: int = 0  #: cycles compared
    replayed: int = 0  #: cycles re-run (the window's and those before it)
    mismatched: int = 0  #: cycles with at least one mismatching field
    first: Mismatch | None = None
    largest: Mismatch | None = None
    revisions_applied: list[int] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  #: why the check could not go on

    @property
    def ok(self) -> bool:
        return self.mismatched == 0 and not self.problems and self.compared > 0

    def note(self, m: Mismatch) -> None:
        if self.first is None:
            self.first = m
        if self.largest is None or m.difference > self.largest.difference:
            self.largest = m


def same_bits(a: float | None, b: float) -> bool:
    """Equal as IEEE doubles (``-0.0`` is not ``0.0``); two NaNs match (JSON keeps no payload)."""
    if a is None:
        return False
    if a == b:  # equal values are equal bits, but for the zeros' signs
        return a != 0.0 or _F64.pack(a) == _F64.pack(b)
    return a != a and b != b


def revisions_from_records(
    records: Iterable[Mapping], parse: Callable[[Mapping], ExperimentConfig]
) -> tuple[list[Revision], list[int]]:
    """The /hil/config records as :class:`Revision` in revision order, and the revision
    numbers missing between 0 and the last one. ``parse(dict) -> ExperimentConfig``."""
    by_rev: dict[int, Revision] = {}
    for rec in records:
        rev = rec.get("revision")
        if not isinstance(rev, int):
            continue
        seq = rec.get("seq")
        if seq is None and rev == 0:
            seq = 0  # revision 0 is the run's own config (hil sim writes it before cycle 0)
        if not isinstance(seq, int):
            raise CheckError(f"/hil/config revision {rev} has no seq: where it applied is unknown")
        by_rev[rev] = Revision(rev, seq, parse(rec["config"]))
    if 0 not in by_rev:
        raise CheckError("no /hil/config revision 0: the logged controller is unknown")
    missing = [k for k in range(max(by_rev) + 1) if k not in by_rev]
    return [by_rev[k] for k in sorted(by_rev)], missing


def revisions_named_in_events(messages: Iterable[str]) -> dict[int, int]:
    """revision -> seq of every run-time change the loop's events name."""
    out: dict[int, int] = {}
    for text in messages:
        m = _REVISION_EVENT.search(text)
        if m:
            out[int(m.group(1))] = int(m.group(2))
    return out


def machine_differences(logged: Mapping[str, str], here: Mapping[str, str]) -> list[str]:
    """``key: logged -> here`` for the metadata that can change a float's last bits."""
    return [
        f"{k}: {logged[k]!r} in the log, {here.get(k)!r} here"
        for k in MACHINE_KEYS
        if k in logged and logged[k] != here.get(k)
    ]


class _Replay:
    """The controller and what the supervisor carried from one cycle to the next."""

    def __init__(self, revisions: Sequence[Revision]):
        first = revisions[0].config
        self.period_s = first.timing.period_s
        self.ctrl: Controller = build_controller(first)
        self.pending = list(revisions[1:])
        self.applied = [revisions[0].revision]
        self.prev: Mapping | None = None

    def apply_revisions(self, seq: int) -> None:
        """Every revision that took effect at or before ``seq`` (apply_config's switch)."""
        while self.pending and self.pending[0].seq <= seq:
            rev = self.pending.pop(0)
            cfg = rev.config
            self.ctrl.switch(build_law(cfg.controller, self.period_s), build_limits(cfg.limits))
            self.applied.append(rev.revision)

    def expected(self, rec: Mapping) -> tuple[float, float, float]:
        """The cycle's (command_applied, command_raw, integrator_state) as re-run."""
        state = rec.get("state")
        prev = self.prev
        was_controlling = prev is not None and prev.get("state") in _CONTROLLING
        if state in _CONTROLLING:
            stepped = True
        elif state == _FAULT:  # a trip after the step keeps the step's output in the record
            stepped = bool(rec.get("command_raw") or rec.get("integrator_state"))
        else:
            stepped = False
        if not stepped:
            return 0.0, 0.0, 0.0
        if not was_controlling:
            self.ctrl.reset()  # entering running
        u = self._step(rec)
        return (u.u if state != _FAULT else 0.0), u.u_unlimited, u.integral

    def _step(self, rec: Mapping):
        ctrl = self.ctrl
        sp = _number(rec, "setpoint_rad_s")
        prev = self.prev
        skipped = rec.get("skipped_cycles") or 0
        if skipped:
            held_speed = 0.0 if prev is None else _number(prev, "speed_rad_s")
            held_sat = prev is not None and bool(_status(prev) & _DRIVE_SATURATED)
            for _ in range(skipped):
                ctrl.step(sp, held_speed, drive_saturated=held_sat)
        sat = bool(_status(rec) & _DRIVE_SATURATED)
        return ctrl.step(sp, _number(rec, "speed_rad_s"), drive_saturated=sat)


def _number(rec: Mapping, key: str) -> float:
    v = rec.get(key)
    return math.nan if v is None else float(v)  # no value: the controller holds (as for NaN)


def _status(rec: Mapping) -> int:
    v = rec.get("encoder_status")
    return v if isinstance(v, int) else 0


def check_cycles(
    cycles: Iterable[tuple[Mapping, bool]], revisions: Sequence[Revision]
) -> CheckResult:
    """Re-run every cycle record in order; compare those marked True (the window's).

    ``cycles``: ``(record, compare)`` pairs of /hil/cycle in seq order, from the run's first
    cycle (the controller's state depends on all of them); ``revisions``: from
    :func:`revisions_from_records`. A seq gap the skipped count does not explain (records
    lost) stops the check, with the gap named in ``problems``.
    """
    res = CheckResult()
    rp = _Replay(revisions)
    for rec, compare in cycles:
        seq = rec.get("seq")
        if not isinstance(seq, int):
            continue
        if rp.prev is not None and not _continues(rp.prev, rec, res):
            break
        rp.apply_revisions(seq)
        want = rp.expected(rec)
        res.replayed += 1
        if compare:
            _compare(rec, want, res)
        rp.prev = rec
    res.revisions_applied = rp.applied
    return res


def _continues(prev: Mapping, rec: Mapping, res: CheckResult) -> bool:
    """Whether ``rec`` follows ``prev`` (seq + 1 + skipped); else the gap is a problem."""
    want = prev["seq"] + 1 + (rec.get("skipped_cycles") or 0)
    if rec["seq"] == want:
        return True
    res.problems.append(
        f"cycle records missing between seq {prev['seq']} and {rec['seq']} (expected seq "
        f"{want} next): the controller's state past them is unknown, the check stops there"
    )
    return False


def _compare(rec: Mapping, want: tuple[float, float, float], res: CheckResult) -> None:
    res.compared += 1
    bad = False
    for key, value in zip(COMPARED, want, strict=True):
        logged = rec.get(key)
        if logged is not None and logged == value and value != 0.0:
            continue  # the common case, decided without packing
        logged = None if logged is None else float(logged)
        if not same_bits(logged, value):
            res.note(Mismatch(rec["seq"], key, logged, value))
            bad = True
    res.mismatched += bad


def with_window(
    cycles: Iterable[tuple[Mapping, int]], lo_ns: int | None, hi_ns: int | None
) -> Iterator[tuple[Mapping, bool]]:
    """``(record, log_time_ns)`` to ``(record, inside [lo, hi])``; stops after ``hi``."""
    for rec, t in cycles:
        if hi_ns is not None and t > hi_ns:
            return
        yield rec, lo_ns is None or t >= lo_ns


def hints(
    res: CheckResult,
    missing_revisions: Sequence[int],
    named_in_events: Mapping[int, int],
    present: Iterable[int],
    machine: Sequence[str],
) -> list[str]:
    """Why a check may have failed: missing revisions, another machine, lost records."""
    out = list(res.problems)
    have = set(present)
    for k in missing_revisions:
        out.append(f"config revision {k} is missing from /hil/config (revisions must be 0..n)")
    for k, seq in sorted(named_in_events.items()):
        if k not in have and k not in missing_revisions:
            out.append(
                f"config revision {k} (seq {seq}) is named in /hil/events but missing "
                "from /hil/config"
            )
    last = res.largest
    if (
        last is not None
        and last.logged is not None
        and last.difference <= LAST_BITS * max(1.0, abs(last.logged))
    ):
        out.append(
            f"every difference is in the last bits (largest {last.difference:.2g}): a sum "
            "rounded in another order, not a lost input; the fractional operators' sums use "
            "np.dot, whose order depends on the BLAS kernel (the CPU, OPENBLAS_CORETYPE): "
            "the log was made with another kernel than this process uses"
        )
    if machine:
        out.append(
            "the log was written on another machine or software stack (sums over long "
            "memories may round differently): " + "; ".join(machine)
        )
    return out
