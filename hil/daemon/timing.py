"""Time for the control loop: clocks, absolute deadlines, real-time knobs, jitter statistics.

The loop never computes "sleep T": it sleeps to the absolute deadline t0 + n*T on
CLOCK_MONOTONIC, so a late wake-up does not shift the cycles after it. ``time.sleep`` (which
CPython implements with ``clock_nanosleep`` on CLOCK_MONOTONIC) takes us to ``spin`` before
the deadline and a short busy wait does the rest: the kernel's wake-up latency plus the
timer slack (50 us by default, PR_SET_TIMERSLACK) would otherwise land on every cycle.
The spin holds the GIL, which is fine only because the daemon's process has no other busy
Python thread (the log writer is a separate process); keep it short.

Two clocks, one interface (``now_ns()``, ``sleep_until(deadline_ns) -> wake_ns``):

- :class:`MonotonicClock`: CLOCK_MONOTONIC ns, for ``hil run``;
- :class:`SimulatedClock`: simulated ns that jump to each deadline, for lockstep runs
  (``hil sim``): the loop then runs as fast as the code does, deterministically.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
MCL_CURRENT = 1
MCL_FUTURE = 2
#: default busy-wait before each deadline (covers the wake-up latency measured in bench/)
DEFAULT_SPIN_NS = 60_000


def sleep_until_ns(deadline_ns: int, spin_ns: int = DEFAULT_SPIN_NS) -> int:
    """Sleep until CLOCK_MONOTONIC reaches ``deadline_ns``; returns the wake time (ns).

    Returns at once (the current time) when the deadline has passed.
    """
    now = time.monotonic_ns()
    rest = deadline_ns - now - spin_ns
    if rest > 0:
        time.sleep(rest * 1e-9)
        now = time.monotonic_ns()
    while now < deadline_ns:
        now = time.monotonic_ns()
    return now


class MonotonicClock:
    """CLOCK_MONOTONIC, with sleep-then-spin to absolute deadlines."""

    lockstep = False

    def __init__(self, spin_ns: int = DEFAULT_SPIN_NS):
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def now_s(self) -> float:
        """Seconds (the in-process emulator's clock in ``hil sim --wall-clock``)."""
        return time.monotonic()

    def sleep_until(self, deadline_ns: int) -> int:
        return sleep_until_ns(deadline_ns, self.spin_ns)


class SimulatedClock:
    """Simulated time: ``sleep_until`` jumps to the deadline; nothing reads the wall clock."""

    lockstep = True

    def __init__(self, start_ns: int = 0):
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def now_s(self) -> float:
        """Seconds (what the emulator's watchdogs read in a one-process run)."""
        return self._now * 1e-9

    def sleep_until(self, deadline_ns: int) -> int:
        if deadline_ns > self._now:
            self._now = int(deadline_ns)
        return self._now


# ---- the process's real-time knobs ---------------------------------------------------------


@dataclass
class RealtimeReport:
    """What :func:`apply_realtime` did: each knob applied, or a warning why not."""

    applied: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def timer_slack_ns() -> int | None:
    """The calling thread's timer slack (PR_GET_TIMERSLACK), None where unknown."""
    try:
        v = _libc().prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    except (OSError, AttributeError):
        return None
    return None if v < 0 else int(v)


def apply_realtime(rt) -> RealtimeReport:
    """Apply ``timing.realtime`` (a RealtimeConfig) to this process; never raises.

    Each knob that fails (no CAP_SYS_NICE for SCHED_FIFO, RLIMIT_MEMLOCK for mlockall, a CPU
    that does not exist) is a warning in the report, and the loop runs without it.
    """
    rep = RealtimeReport()
    try:
        sys.setswitchinterval(rt.gil_switch_interval_s)
        rep.applied.append(f"sys.setswitchinterval({rt.gil_switch_interval_s:g} s)")
    except (ValueError, OverflowError) as exc:
        rep.warnings.append(f"sys.setswitchinterval({rt.gil_switch_interval_s}) failed: {exc}")
    try:
        libc = _libc()
    except OSError as exc:
        libc = None
        rep.warnings.append(f"libc not found ({exc}): timer slack and mlockall not set")
    if libc is not None:
        if libc.prctl(PR_SET_TIMERSLACK, int(rt.timer_slack_ns), 0, 0, 0) == 0:
            rep.applied.append(f"PR_SET_TIMERSLACK {rt.timer_slack_ns} ns")
        else:
            rep.warnings.append(f"PR_SET_TIMERSLACK failed: {os.strerror(ctypes.get_errno())}")
        if rt.lock_memory:
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                rep.applied.append("mlockall(MCL_CURRENT | MCL_FUTURE)")
            else:
                rep.warnings.append(
                    f"mlockall failed: {os.strerror(ctypes.get_errno())} "
                    "(needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK)"
                )
    if rt.cpu_affinity is not None:
        try:
            os.sched_setaffinity(0, set(rt.cpu_affinity))
            rep.applied.append(f"CPU affinity {sorted(rt.cpu_affinity)}")
        except (OSError, ValueError) as exc:
            rep.warnings.append(f"CPU affinity {list(rt.cpu_affinity)} failed: {exc}")
    if rt.sched_fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.sched_fifo_priority))
            rep.applied.append(f"SCHED_FIFO priority {rt.sched_fifo_priority}")
        except (OSError, AttributeError) as exc:
            rep.warnings.append(
                f"SCHED_FIFO priority {rt.sched_fifo_priority} failed: {exc} "
                "(needs CAP_SYS_NICE or an rtprio limit)"
            )
    return rep


def apply_realtime_logged(rt, event: Callable[[str, str], object]) -> RealtimeReport:
    """:func:`apply_realtime`, each knob applied an ``info`` event and each failure a
    ``warning`` (``event(level, message)``: a loop's :meth:`event`), so the log says how the
    run was scheduled (`hil run`, `hil identify`'s open loop, `hil sim --wall-clock`)."""
    rep = apply_realtime(rt)
    for what in rep.applied:
        event("info", f"realtime: {what}")
    for what in rep.warnings:
        event("warning", f"realtime: {what}")
    return rep


# ---- jitter statistics -----------------------------------------------------------------------


def _pcts(values: array) -> tuple[float, float, float]:
    if not len(values):
        return (float("nan"),) * 3
    a = np.frombuffer(values, dtype=np.float64)
    med, p99 = np.percentile(a, (50, 99))
    return float(med), float(p99), float(a.max())


#: histogram bins of a bounded run's whole-run percentiles: 1 us wide, 0-100 ms, then overflow
HIST_BIN_US = 1.0
HIST_BINS = 100_000


class _Histogram:
    """Counts per 1 us bin: a days-long run's percentiles in constant memory (+-1 us)."""

    def __init__(self) -> None:
        self.counts = np.zeros(HIST_BINS + 1, dtype=np.int64)
        self.max = float("nan")
        self.n = 0

    def add(self, samples: array) -> None:
        if not len(samples):
            return
        a = np.frombuffer(samples, dtype=np.float64)
        idx = np.clip((a / HIST_BIN_US).astype(np.int64), 0, HIST_BINS)
        self.counts += np.bincount(idx, minlength=HIST_BINS + 1)
        mx = float(a.max())
        self.max = mx if self.n == 0 else max(self.max, mx)
        self.n += len(a)

    def pcts(self) -> tuple[float, float, float]:
        """(median, p99, max); a percentile is its bin's upper edge."""
        if self.n == 0:
            return (float("nan"),) * 3
        cum = np.cumsum(self.counts)
        med, p99 = (float(np.searchsorted(cum, q * self.n) + 1) * HIST_BIN_US for q in (0.5, 0.99))
        return min(med, self.max), min(p99, self.max), self.max


class JitterStats:
    """Per-cycle wake lateness and wake-to-COMMAND time, in 1 s windows and for the whole run.

    ``add`` is called once per cycle (two array appends); ``window()`` once per second
    computes the percentiles of the window for a /hil/stats record and starts a new one.
    ``keep`` (a daemon that runs for days): only the last ``keep`` samples are kept, and the
    whole run's percentiles come from a 1 us histogram (constant memory).
    """

    def __init__(self, keep: int | None = None) -> None:
        self.lateness_us = array("d")
        self.cycle_us = array("d")
        self.keep = keep
        self._hist = None if keep is None else (_Histogram(), _Histogram())
        self._w0 = 0
        self.overruns = 0
        self.skipped = 0

    def add(self, lateness_us: float, cycle_us: float) -> None:
        self.lateness_us.append(lateness_us)
        self.cycle_us.append(cycle_us)

    def window(self) -> dict:
        """Statistics of the cycles since the last call."""
        i = self._w0
        lat = self.lateness_us[i:]
        cyc = self.cycle_us[i:]
        self._w0 = len(self.cycle_us)
        if self._hist is not None:
            self._hist[0].add(lat)
            self._hist[1].add(cyc)
            self._trim()
        lm, lp, lx = _pcts(lat)
        cm, cp, cx = _pcts(cyc)
        return {
            "window_cycles": len(cyc),
            "lateness_median_us": lm,
            "lateness_p99_us": lp,
            "lateness_max_us": lx,
            "cycle_median_us": cm,
            "cycle_p99_us": cp,
            "cycle_max_us": cx,
        }

    def _trim(self) -> None:
        extra = len(self.cycle_us) - self.keep
        if extra > self.keep:  # amortised: trim to keep once twice as many are held
            del self.lateness_us[:extra]
            del self.cycle_us[:extra]
            self._w0 -= extra

    def since_start(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(lateness, cycle) (median, p99, max) of the whole run (up to the last window)."""
        if self._hist is None:
            return _pcts(self.lateness_us), _pcts(self.cycle_us)
        return self._hist[0].pcts(), self._hist[1].pcts()

    def summary(self) -> dict:
        """The whole run's percentiles (lateness and cycle time, us)."""
        if self._hist is not None:
            self.window()  # the last part into the histogram
        (lm, lp, lx), (cm, cp, cx) = self.since_start()
        return {
            "lateness_us": {"median": lm, "p99": lp, "max": lx},
            "cycle_us": {"median": cm, "p99": cp, "max": cx},
            "overruns": self.overruns,
            "skipped_cycles": self.skipped,
        }


def percentiles_us(samples) -> dict:
    """``{"median", "p99", "max", "n"}`` of a run of samples (us); None values when empty."""
    if not len(samples):
        return {"median": None, "p99": None, "max": None, "n": 0}
    m, p, x = _pcts(samples)
    return {"median": m, "p99": p, "max": x, "n": len(samples)}
