"""`hil replay FILE --bus INTERFACE:CHANNEL`: a log's frames back on a bus, with their gaps.

Like can-utils' canplayer and ``ros2 bag play``: the frames of /can/tx (and /can/rx) are sent
again, each at its log time's offset from the first selected frame, divided by ``--rate``,
on an absolute schedule (``t0 + gap / rate``: a late frame never delays the ones after it).
Each wait sleeps until about 1 ms before the frame's time and spins the rest, so the send
starts within microseconds of its time on an idle machine; the error (send start - its
time) is measured for every frame and reported (median, p99, max; frames more than 1 ms late
are counted as late).

Safe by default, because a replay on a real rig moves a motor:

* only the daemon's own frames are chosen unless ``--ids`` names others: /can/tx, minus
  COMMAND (the drive's set point); a COMMAND is only sent when ``--ids`` names its id;
* COMMAND, the rig's ids (ENCODER, HEARTBEAT, EMCY) and any id that is not the daemon's
  (or every id, when the log has no /hil/config naming the daemon's address) need
  ``--force``, and so does any bus but python-can's ``virtual`` or a SocketCAN channel
  named ``vcan*``;
* python-can's ``udp_multicast`` is refused even with ``--force``: it leaves the machine.

Every check runs before the bus is opened: a refused replay exits with status 2 and sends
nothing. Ctrl-C (or SIGTERM) stops between two frames; the summary says so.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TypeVar

import can

from hil.mcapio.reader import LogReader
from hil.mcapio.topics import CAN_RX, CAN_TX, CONFIG, FRAME_TOPICS
from hil.replay.window import Window, WindowError
from hil.schema import ConfigError

EXIT_CONFIG = 2  # hil.commands.common.EXIT_CONFIG (not imported: it pulls in signal handling)
EXIT_BUS_LOST = 1

#: python-can interfaces refused even with --force: udp_multicast sends to the network
NEVER_INTERFACES = frozenset({"udp_multicast"})
#: the last part of each wait is a busy spin: time.sleep wakes up ~0.06 ms late on an idle
#: machine (the kernel's 50 us timer slack), more on a loaded one; a spin of up to 1 ms
#: absorbs that (``--spin-us``)
SPIN_NS = 1_000_000
#: ... but never longer than this share of the time since the previous frame was due, so the
#: player uses at most a quarter of a core (a 1 kHz replay spinning 1 ms per frame would use
#: all of one, starve a daemon under test beside it and be preempted by the scheduler)
SPIN_SHARE = 0.25
MAX_SPIN_US = 10_000
#: a sleep never lasts longer than this, so Ctrl-C stops a replay within it
MAX_SLEEP_S = 0.05
#: a frame whose send starts later than this after its time is counted as late (the issue's
#: p99 bound on vcan)
LATE_US = 1000
#: the first frame's time is this far after the replay starts (the bus is open, caches warm)
LEAD_NS = 2_000_000
#: a send waits this long for room in the transmit queue before it counts as failed
SEND_TIMEOUT_S = 0.005
PROGRESS_EVERY_S = 0.5
#: a selection up to this many frames (~300 B each) is held in memory: no reading while sending
CACHE_FRAMES = 200_000
#: the interpreter's thread switch interval while sending (default 5 ms): the sender gets the
#: interpreter back from the read-ahead thread within this, well inside the spin
SWITCH_INTERVAL_S = 0.0002

T = TypeVar("T")


# ---- options ----------------------------------------------------------------------------


def add_play_arguments(p: argparse.ArgumentParser) -> None:
    """``--bus INTERFACE:CHANNEL`` and its options (``--json``/``--force``/``-q`` if not there)."""
    g = p.add_argument_group("--bus: frames back on a CAN bus (like canplayer)")
    g.add_argument(
        "--bus",
        metavar="INTERFACE:CHANNEL",
        help="put the log's frames back on this python-can bus (virtual:NAME, socketcan:vcan0)",
    )
    g.add_argument(
        "--rate",
        type=float,
        metavar="X",
        help="speed factor: 2 plays twice as fast (gaps halved); default 1",
    )
    g.add_argument(
        "--loop",
        type=int,
        default=1,
        metavar="N",
        help="play the selection N times (0: until Ctrl-C); default 1",
    )
    g.add_argument(
        "--ignore-timing", action="store_true", help="send as fast as possible, ignoring the gaps"
    )
    g.add_argument(
        "--spin-us",
        type=int,
        default=SPIN_NS // 1000,
        metavar="US",
        help=f"busy-wait the last US before each frame (at most {SPIN_SHARE * 100:.0f} %% of "
        "its gap); 0: sleep only, kinder to a loaded machine; default %(default)s",
    )
    g.add_argument(
        "--ids",
        metavar="LIST",
        help="comma-separated ids to send, hex (0x110,131) or DBC names (SYNC); default: "
        "the daemon's own frames (/can/tx) but COMMAND",
    )
    _add_once(
        g,
        p,
        "--force",
        help="allow COMMAND, the rig's ids, foreign ids and a bus other than virtual/vcan*",
    )
    _add_once(g, p, "--json", help="print the summary as JSON")
    _add_once(g, p, "-q", "--quiet", help="no progress line")


def _add_once(g, p: argparse.ArgumentParser, *flags: str, help: str) -> None:
    """A store_true flag, unless the command's parser already has it (``--json`` on every
    mode of `hil replay`): one option, one meaning to the user."""
    if not any(f in p._option_string_actions for f in flags):
        g.add_argument(*flags, action="store_true", help=help)


@dataclass(frozen=True)
class PlayOptions:
    """The checked ``--bus`` options."""

    interface: str
    channel: str
    rate: float = 1.0
    loops: int = 1  # 0: forever
    ignore_timing: bool = False
    ids: tuple[str, ...] | None = None  # as given (hex or names): resolved against the log
    force: bool = False
    spin_ns: int = SPIN_NS

    @property
    def bus(self) -> str:
        return f"{self.interface}:{self.channel}"


def parse_bus(text: str) -> tuple[str, str]:
    """``INTERFACE:CHANNEL`` -> (interface, channel); both parts needed (no python-can
    defaults: a replay goes to the bus named on its command line, and nowhere else)."""
    interface, sep, channel = (text or "").partition(":")
    if not sep or not interface.strip() or not channel.strip():
        raise ConfigError(
            "--bus",
            text,
            "expected INTERFACE:CHANNEL (a python-can interface and channel), "
            "e.g. virtual:replay0 or socketcan:vcan0",
        )
    return interface.strip(), channel.strip()


def options_from(args: argparse.Namespace) -> PlayOptions:
    """The ``--bus`` options of ``args``, checked (ConfigError names the option)."""
    interface, channel = parse_bus(args.bus)
    rate = getattr(args, "rate", None)
    ignore = bool(getattr(args, "ignore_timing", False))
    if rate is not None and ignore:
        raise ConfigError("--rate", rate, "has no meaning with --ignore-timing; give one of them")
    if rate is not None and not (0 < rate < math.inf):
        raise ConfigError("--rate", rate, "must be a finite speed factor > 0 (2: twice as fast)")
    loops = getattr(args, "loop", 1)
    if loops is None or loops < 0:
        raise ConfigError("--loop", loops, "must be a whole number >= 0 (0: until Ctrl-C)")
    spin_us = getattr(args, "spin_us", SPIN_NS // 1000)
    if spin_us is None or not 0 <= spin_us <= MAX_SPIN_US:
        raise ConfigError(
            "--spin-us", spin_us, f"must be a whole number of us from 0 to {MAX_SPIN_US}"
        )
    ids = getattr(args, "ids", None)
    given = None
    if ids is not None:
        given = tuple(t.strip() for t in ids.split(",") if t.strip())
        if not given:
            raise ConfigError("--ids", ids, "names no id; give hex ids (0x110,0x131) or names")
    return PlayOptions(
        interface,
        channel,
        1.0 if rate is None else float(rate),
        loops,
        ignore,
        given,
        bool(getattr(args, "force", False)),
        spin_us * 1000,
    )


# ---- safety -----------------------------------------------------------------------------


def bus_refusal(interface: str, channel: str, force: bool) -> str | None:
    """Why sending on this bus is refused, or None. udp_multicast always; anything but
    python-can's virtual bus or a ``vcan*`` SocketCAN channel without ``force``."""
    iface = interface.lower()
    if iface in NEVER_INTERFACES:
        return (
            f"--bus {interface}:{channel}: python-can's {iface} interface sends over the "
            "network, beyond this machine; refused, also with --force"
        )
    if iface == "virtual" or (iface == "socketcan" and channel.startswith("vcan")):
        return None
    if force:
        return None
    return (
        f"--bus {interface}:{channel}: not a test bus (python-can's virtual, or socketcan on a "
        "channel named vcan*); a real bus needs --force"
    )


@dataclass(frozen=True)
class FrameRoles:
    """Whose each id is, from the log's /hil/config (the daemon's node id and id base)."""

    names: dict[int, str] = field(default_factory=dict)  # id -> DBC message name
    daemon_own: frozenset[int] = frozenset()  # the daemon's sends that are safe: SYNC, heartbeat
    command: int | None = None
    address: str = ""  # "node 1, id base 0x100"; "" when the log does not say

    @classmethod
    def for_address(cls, node_id: int, id_base: int) -> FrameRoles:
        from drivers.protocol import COMMAND, RIG_RX, Protocol

        ids = Protocol(node_id, id_base).ids
        own = frozenset(ids[n] for n in RIG_RX if n != COMMAND)
        names = {i: n for n, i in ids.items()}
        return cls(names, own, ids[COMMAND], f"node {node_id}, id base {id_base:#x}")

    def label(self, ident: int) -> str:
        name = self.names.get(ident)
        return f"{ident:#x}" + (f" {name}" if name else "")

    def why_forced(self, ident: int, extended: bool) -> str | None:
        """Why sending this id needs --force, or None (one of the daemon's safe frames)."""
        if not self.address:
            return "the log has no /hil/config saying which ids are the daemon's"
        if extended:
            return "an extended id (not the rig protocol's)"
        if ident == self.command:
            return "COMMAND: it drives the rig's motor"
        if ident in self.daemon_own:
            return None
        if ident in self.names:
            return "the rig's frame (it would pose as a rig to a daemon on the bus)"
        return "not the daemon's id"


def roles_from(reader: LogReader) -> FrameRoles:
    """The roles of the first /hil/config record's address (empty when there is none)."""
    for rec in reader.records(CONFIG):
        bus = (rec.get("config") or {}).get("bus") or {}
        node, base = bus.get("node_id"), bus.get("id_base")
        if isinstance(node, int) and isinstance(base, int):
            try:
                return FrameRoles.for_address(node, base)
            except ValueError:
                break
        break
    return FrameRoles()


def resolve_ids(given: tuple[str, ...], roles: FrameRoles) -> frozenset[int]:
    """``--ids`` items as ids: hex (``0x131``, ``131``) or DBC names (``COMMAND``)."""
    by_name = {n.lower(): i for i, n in roles.names.items()}
    out = set()
    for item in given:
        if item.lower() in by_name:
            out.add(by_name[item.lower()])
            continue
        try:
            ident = int(item, 16)
        except ValueError:
            ident = -1
        if not 0 <= ident <= 0x1FFFFFFF:
            names = ", ".join(sorted(roles.names.values())) or "none: the log has no /hil/config"
            raise ConfigError(
                "--ids", item, f"expected a hex CAN id 0..0x1fffffff or a message name ({names})"
            )
        out.add(ident)
    return frozenset(out)


# ---- what is sent -----------------------------------------------------------------------


@dataclass(frozen=True)
class Selection:
    """Which frames are sent: of ``topics``, with an id in ``ids`` (None: all but COMMAND)."""

    topics: tuple[str, ...]
    ids: frozenset[int] | None
    command: int | None

    def wants(self, msg: can.Message) -> bool:
        if self.ids is None:
            return msg.arbitration_id != self.command or msg.is_extended_id
        return msg.arbitration_id in self.ids


def selection_from(opts: PlayOptions, window: Window, roles: FrameRoles) -> Selection:
    """``--topics`` (frame topics only) and ``--ids``; default: /can/tx, or both frame
    topics when ``--ids`` chooses the ids."""
    ids = resolve_ids(opts.ids, roles) if opts.ids is not None else None
    if window.topics is None:
        topics = (CAN_TX,) if ids is None else (CAN_RX, CAN_TX)
    else:
        topics = tuple(t for t in (CAN_RX, CAN_TX) if t in window.topics)
        if not topics:
            raise ConfigError(
                "--topics",
                ",".join(sorted(window.topics)),
                f"names no frame topic; --bus plays {CAN_TX} (default) and {CAN_RX}",
            )
    return Selection(topics, ids, roles.command)


@dataclass
class Plan:
    """What one pass of the selection holds (read before anything is sent)."""

    frames: int = 0
    per_id: Counter[tuple[int, bool]] = field(default_factory=Counter)  # (id, extended)
    fd: bool = False
    first_ns: int | None = None
    last_ns: int | None = None
    bad_records: int = 0
    error_frames: int = 0
    held: list[tuple[int, can.Message]] | None = field(default=None, repr=False)

    @property
    def span_ns(self) -> int:
        return 0 if self.first_ns is None or self.last_ns is None else self.last_ns - self.first_ns


def selected_frames(
    reader: LogReader, window: Window, sel: Selection, plan: Plan | None = None
) -> Iterator[tuple[int, can.Message]]:
    """(log time ns, frame) of the selection in log order; a bad record or an error frame is
    skipped (counted in ``plan``)."""
    from hil.mcapio.can_plugin import frame_from_record  # the one record -> frame rule

    for m in window.messages(reader, sel.topics):
        if m.topic not in FRAME_TOPICS:
            continue
        try:
            msg = frame_from_record(m.record())
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError):
            if plan is not None:
                plan.bad_records += 1
            continue
        if msg.is_error_frame:
            if plan is not None:
                plan.error_frames += 1
            continue
        if sel.wants(msg):
            msg.channel = None  # never the recorded channel: socketcan would send there
            yield m.log_time_ns, msg


def plan_of(reader: LogReader, window: Window, sel: Selection) -> Plan:
    """The selection counted in one read; kept in ``plan.held`` up to CACHE_FRAMES frames."""
    plan = Plan()
    held: list[tuple[int, can.Message]] | None = []
    for t, msg in selected_frames(reader, window, sel, plan):
        if held is not None:
            held.append((t, msg))
            if len(held) > CACHE_FRAMES:
                held = None
        plan.frames += 1
        plan.per_id[(msg.arbitration_id, msg.is_extended_id)] += 1
        plan.fd = plan.fd or msg.is_fd
        plan.first_ns = t if plan.first_ns is None else min(plan.first_ns, t)
        plan.last_ns = t if plan.last_ns is None else max(plan.last_ns, t)
    plan.held = held
    return plan


def frame_refusal(plan: Plan, roles: FrameRoles, force: bool) -> str | None:
    """Why the selection needs --force (each id and why), or None."""
    if force:
        return None
    why = []
    for (ident, ext), n in sorted(plan.per_id.items()):
        reason = roles.why_forced(ident, ext)
        if reason is not None:
            why.append(f"{roles.label(ident)} ({n} frames): {reason}")
    if not why:
        return None
    own = ", ".join(roles.label(i) for i in sorted(roles.daemon_own)) or "none known"
    return (
        f"the selection holds frames that need --force: {'; '.join(why)}. Without --force "
        f"only the daemon's own frames are sent ({own})"
    )


# ---- timing (pure arithmetic, then the waiting) -----------------------------------------


def target_ns(start_ns: int, loop: int, span_ns: int, t_ns: int, first_ns: int, rate: float) -> int:
    """When a frame is due: the run's start, plus whole passes, plus its offset, over rate.
    Computed from the start each time, so rounding never accumulates."""
    return start_ns + round((loop * span_ns + (t_ns - first_ns)) / rate)


def nearest_rank(hist: Counter[int], q: float) -> int | None:
    """The nearest-rank ``q`` quantile (0 < q <= 1) of a histogram value -> count."""
    n = sum(hist.values())
    if n == 0:
        return None
    rank = max(1, math.ceil(q * n))
    seen = 0
    for value in sorted(hist):
        seen += hist[value]
        if seen >= rank:
            return value
    return max(hist)


def spin_for(gap_ns: int | None, spin_ns: int, share: float = SPIN_SHARE) -> int:
    """The spin before a frame due ``gap_ns`` after the previous one (None: the first)."""
    if gap_ns is None:
        return spin_ns
    return max(0, min(spin_ns, int(share * gap_ns)))


class Pacer:
    """Waits for absolute monotonic times: sleep until the spin before, then spin."""

    def __init__(
        self,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], object] = time.sleep,
        should_stop: Callable[[], bool] = lambda: False,
        spin_ns: int = SPIN_NS,
    ) -> None:
        self.clock = clock
        self.sleep = sleep
        self.should_stop = should_stop
        self.spin_ns = spin_ns
        self._last_target: int | None = None

    def wait_until(self, target: int) -> int | None:
        """The clock when ``target`` has come, or None when told to stop meanwhile."""
        last, self._last_target = self._last_target, target
        spin = spin_for(None if last is None else target - last, self.spin_ns)
        while True:
            now = self.clock()
            left = target - now
            if left <= 0:
                return now
            if self.should_stop():
                return None
            if left > spin:
                self.sleep(min((left - spin) / 1e9, MAX_SLEEP_S))


@dataclass
class PlayStats:
    """What a replay did: frames per id, failed sends, and each frame's timing error."""

    sent: int = 0
    per_id: Counter[str] = field(default_factory=Counter)
    send_failed: int = 0
    late: int = 0
    error_us: Counter[int] = field(default_factory=Counter)  # whole us -> frames (bounded)
    max_error_ns: int = 0
    loops_done: int = 0
    stopped_by: str | None = None
    bus_lost: str | None = None

    def note(self, ident: int, ok: bool, error_ns: int | None) -> None:
        if not ok:
            self.send_failed += 1
        else:
            self.sent += 1
            self.per_id[f"{ident:#x}"] += 1
        if error_ns is not None:
            self.error_us[error_ns // 1000] += 1
            self.max_error_ns = max(self.max_error_ns, error_ns)
            if error_ns > LATE_US * 1000:
                self.late += 1

    def timing(self) -> dict | None:
        if not self.error_us:
            return None
        return {
            "median": nearest_rank(self.error_us, 0.5),
            "p99": nearest_rank(self.error_us, 0.99),
            "max": self.max_error_ns / 1e3,
        }


class _Progress:
    """One line on stderr, rewritten in place, when stderr is a terminal."""

    def __init__(self, enabled: bool, per_loop: int, loops: int) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.per_loop, self.loops = per_loop, loops
        self._last = time.monotonic()
        self.shown = False

    def __call__(self, stats: PlayStats, loop: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < PROGRESS_EVERY_S:
            return
        self._last = now
        of = f"/{self.loops}" if self.loops else " (until Ctrl-C)"
        print(
            f"\rhil replay --bus: {stats.sent} frames sent, pass {loop + 1}{of}, "
            f"{stats.late} late  ",
            end="",
            file=sys.stderr,
        )
        self.shown = True

    def done(self) -> None:
        if self.shown:
            print(file=sys.stderr)


def play(
    send: Callable[[can.Message], bool],
    frames: Callable[[], Iterator[tuple[int, can.Message]]],
    plan: Plan,
    opts: PlayOptions,
    pacer: Pacer,
    progress: Callable[[PlayStats, int], None] = lambda s, n: None,
    stats: PlayStats | None = None,
) -> PlayStats:
    """Send ``frames()`` ``opts.loops`` times (0: until stopped) on the absolute schedule."""
    stats = PlayStats() if stats is None else stats
    first = plan.first_ns or 0
    start = pacer.clock() + LEAD_NS
    loop = 0
    while opts.loops == 0 or loop < opts.loops:
        for t, msg in frames():
            error = None
            if opts.ignore_timing:
                if pacer.should_stop():
                    return stats
            else:
                due = target_ns(start, loop, plan.span_ns, t, first, opts.rate)
                now = pacer.wait_until(due)
                if now is None:
                    return stats
                error = now - due
            stats.note(msg.arbitration_id, send(msg), error)
            progress(stats, loop)
        loop += 1
        stats.loops_done = loop
    return stats


# ---- the command ------------------------------------------------------------------------


def play_main(args: argparse.Namespace, reader: LogReader, window: Window) -> int:
    """`hil replay FILE --bus ...`: check everything, then send; 2 when refused (nothing
    sent), 1 when the bus was lost, 128 + signal when stopped by a signal, else 0."""
    try:
        opts = options_from(args)
        refusal = bus_refusal(opts.interface, opts.channel, opts.force)
        if refusal is None:
            roles = roles_from(reader)
            sel = selection_from(opts, window, roles)
            plan = plan_of(reader, window, sel)
            refusal = frame_refusal(plan, roles, opts.force) or _empty(plan, sel)
    except (ConfigError, WindowError) as exc:
        refusal = str(exc)
    if refusal is not None:
        print(f"hil replay: refused: {refusal}", file=sys.stderr)
        return EXIT_CONFIG
    return _run(args, reader, window, opts, roles, sel, plan)


def _empty(plan: Plan, sel: Selection) -> str | None:
    if plan.frames:
        return None
    chosen = (
        "all ids but COMMAND" if sel.ids is None else ", ".join(f"{i:#x}" for i in sorted(sel.ids))
    )
    return f"no frame to send: {', '.join(sel.topics)} hold none of {chosen} in the window"


def _run(
    args: argparse.Namespace,
    reader: LogReader,
    window: Window,
    opts: PlayOptions,
    roles: FrameRoles,
    sel: Selection,
    plan: Plan,
) -> int:
    """Open the bus and play; the summary on stdout."""
    from drivers.bus import BusLost, BusOpenError, RigBus, open_bus
    from hil.commands.common import Stopper

    kwargs = {"interface": opts.interface, "channel": opts.channel}
    if plan.fd:
        kwargs["fd"] = True
    try:
        bus = RigBus(open_bus(**kwargs))
    except BusOpenError as exc:
        print(f"hil replay: --bus {opts.bus}: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    quiet = bool(getattr(args, "quiet", False))
    progress = _Progress(not quiet, plan.frames, opts.loops)
    t_wall = time.monotonic()
    with Stopper() as stopper, bus:
        pacer = Pacer(should_stop=stopper.event.is_set, spin_ns=opts.spin_ns)
        stats = PlayStats()
        frames = _frame_source(reader, window, sel, plan, stopper.event.is_set)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        try:
            play(lambda m: bus.send(m, SEND_TIMEOUT_S), frames, plan, opts, pacer, progress, stats)
        except BusLost as exc:
            stats.bus_lost = str(exc)
        finally:
            sys.setswitchinterval(switch)
        if stopper.signal is not None:
            stats.stopped_by = _signal_name(stopper.signal)
    progress.done()
    out = summary(opts, reader, sel, plan, roles, stats, time.monotonic() - t_wall)
    print(json.dumps(out, indent=2) if getattr(args, "json", False) else format_summary(out))
    if stats.bus_lost:
        return EXIT_BUS_LOST
    return 128 + stopper.signal if stopper.signal is not None else 0


def _frame_source(
    reader: LogReader,
    window: Window,
    sel: Selection,
    plan: Plan,
    should_stop: Callable[[], bool],
) -> Callable[[], Iterator[tuple[int, can.Message]]]:
    """Each pass's frames: from memory when the selection is small (held since it was
    counted), else read ahead by a thread (a chunk of the log takes milliseconds to decode)."""
    held = plan.held
    if held is not None:
        return lambda: iter(held)
    return lambda: iter(ReadAhead(selected_frames(reader, window, sel), should_stop))


class ReadAhead:
    """``source``'s items, read by a thread up to ``depth`` items ahead of the caller; an
    exception in the thread is raised in the caller."""

    _DONE = object()

    def __init__(
        self, source: Iterator[T], should_stop: Callable[[], bool], depth: int = 4096
    ) -> None:
        self.source = source
        self.should_stop = should_stop
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self.quit = threading.Event()

    def _put(self, item: object) -> bool:
        while not self.quit.is_set():
            try:
                self.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _fill(self) -> None:
        try:
            for item in self.source:
                if not self._put(item):
                    return
        except BaseException as exc:  # handed to the caller, raised there
            self._put(exc)
            return
        self._put(self._DONE)

    def __iter__(self) -> Iterator[T]:
        thread = threading.Thread(target=self._fill, name="hil-replay-read-ahead", daemon=True)
        thread.start()
        try:
            while True:
                try:
                    item = self.q.get(timeout=0.1)
                except queue.Empty:
                    if self.should_stop():
                        return
                    continue
                if item is self._DONE:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            self.quit.set()
            thread.join(timeout=5)


def _signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name


def summary(
    opts: PlayOptions,
    reader: LogReader,
    sel: Selection,
    plan: Plan,
    roles: FrameRoles,
    stats: PlayStats,
    wall_s: float,
) -> dict:
    """The replay's summary (what ``--json`` prints)."""
    return {
        "bus": opts.bus,
        "file": str(reader.path),
        "topics": list(sel.topics),
        "frames_per_pass": plan.frames,
        "frames_sent": stats.sent,
        "per_id": dict(sorted(stats.per_id.items())),
        "names": {f"{i:#x}": roles.names[i] for i, _ in plan.per_id if i in roles.names},
        "passes": stats.loops_done,
        "rate": None if opts.ignore_timing else opts.rate,
        "ignore_timing": opts.ignore_timing,
        "send_failed": stats.send_failed,
        "late_frames": stats.late,
        "late_threshold_us": LATE_US,
        "timing_error_us": stats.timing(),
        "bad_records_skipped": plan.bad_records,
        "error_frames_skipped": plan.error_frames,
        "wall_s": wall_s,
        "stopped_by": stats.stopped_by,
        "bus_lost": stats.bus_lost,
    }


def format_summary(s: dict) -> str:
    per = ", ".join(
        f"{k}{' ' + s['names'][k] if k in s['names'] else ''} {n}" for k, n in s["per_id"].items()
    )
    lines = [
        f"hil replay --bus {s['bus']}: {s['frames_sent']} frames sent ({per or 'none'}) in "
        f"{s['passes']} pass(es) of {s['frames_per_pass']}, {s['wall_s']:.2f} s",
    ]
    t = s["timing_error_us"]
    if t is not None:
        lines.append(
            f"  timing error median {t['median']} us, p99 {t['p99']} us, max {t['max']:.0f} us; "
            f"{s['late_frames']} frames later than {s['late_threshold_us']} us"
        )
    for key, text in (
        ("send_failed", "sends failed (transmit queue full)"),
        ("bad_records_skipped", "bad frame records skipped"),
        ("error_frames_skipped", "error frames skipped"),
    ):
        if s[key]:
            lines.append(f"  {s[key]} {text}")
    if s["stopped_by"]:
        lines.append(f"  stopped by {s['stopped_by']}")
    if s["bus_lost"]:
        lines.append(f"  {s['bus_lost']}")
    return "\n".join(lines)
