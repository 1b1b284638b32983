"""The log sink the daemon, the emulator and ``hil sim`` write through.

``open_sink(path_or_dir, logging_cfg)`` returns a :class:`Sink`; ``sink.put(topic, record)``
is bounded and non-blocking (a full queue counts a drop and returns False at once);
``sink.put_many([(topic, record, log_time_ns), ...])`` hands off all of a control cycle's
records at once (all or none); ``sink.close()`` drains and finalises (idempotent). Disk
writes and compression happen in a separate writer process fed through a shared-memory
ring (``writer: process``, the default), because a busy second thread in the loop's
process delays a 1 kHz loop through the GIL; ``writer: thread`` keeps them in a thread of
this process (measured worse, see bench/bench_mcaplog.py).

The process writer's ``put``/``put_many`` turns a call's records into one frame with one
``orjson.dumps`` of the batch in the caller's thread (:mod:`hil.mcapio.handoff`), the least
work for a real-time loop, and the writer process cuts out each record's JSON; the lossless
``put_many_wait`` (lockstep ``hil sim``) encodes each record here instead, which leaves the
writer less to do (``_producer`` says why; bench/bench_writer.py measures both sides). A record is a JSON-able dict
(numpy scalars are accepted); the sink copies it at ``put`` (process writer) or keeps it
until written (thread writer): do not mutate it after ``put``.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import json
import logging
import os
import pickle
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.mcapio import handoff, schemas
from hil.mcapio.meta import PROJECT_DIR, run_metadata
from hil.mcapio.parts import FileSpec, first_part_name, part_path, rotation_for
from hil.mcapio.ring import Ring, create_memfd
from hil.mcapio.topics import EVENTS, FRAME_TOPICS

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from hil.config import LoggingConfig
    from hil.mcapio.pump import Pump

#: one record handed to :meth:`Sink.put_many`: (topic, record, log_time_ns or None for now)
Item = tuple[str, dict, "int | None"]

log = logging.getLogger("hil.mcapio")

#: Ring bytes per queued record (a pickled 25-field cycle record is ~0.53 kB, a frame ~0.25 kB).
RING_BYTES_PER_RECORD = 640
MIN_RING_BYTES = 1 << 20
WRITER_START_TIMEOUT_S = 120.0
WRITER_CLOSE_TIMEOUT_S = 120.0

#: Compressed bytes per cycle, measured (zstd level 1, 0.5 s chunks): a 5 s `hil sim` log of
#: the default config (/hil/cycle, /can/rx, /can/tx, /plant/state, heartbeats, stats) took
#: 351 bytes per cycle, 227 without frames (tests/test_mcaplog.py checks both within 10 %).
BYTES_PER_CYCLE_WITH_FRAMES = 355
BYTES_PER_CYCLE_NO_FRAMES = 230
#: Safety factor on the estimate (other compression, noisier data).
SPACE_MARGIN = 2.0


@dataclass
class SinkResult:
    """What ``close()`` found: the file, what was written and dropped, and whether it is whole."""

    path: Path | None
    complete: bool
    records_written: int = 0
    dropped: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    bytes: int = 0
    error: str = ""  # why the log is incomplete ("" when complete)
    writer_cpu_s: float = 0.0  # CPU time the writer process or thread used (0: not measured)
    lost: int = 0  # records accepted by put that are not in the file (counted in dropped too)
    #: every file of the run in order (one without rotation; see hil.mcapio.parts)
    parts: list[Path] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.parts and self.path is not None:
            self.parts = [self.path]

    @property
    def reason(self) -> str:
        """Why the log is incomplete (the same as ``error``)."""
        return self.error

    @property
    def whole(self) -> bool:
        """Complete and nothing dropped: every record the run put is in the file. A run
        whose log is not whole fails (status 1), even when the file itself is finished."""
        return self.complete and self.dropped == 0


class Sink:
    """Base: the contract every sink keeps."""

    path: Path | None = None
    #: False when ``logging.frames`` is off: producers skip building /can/* records
    logs_frames: bool = True
    #: False when every record is discarded (:class:`NullSink`): producers build none
    logs_records: bool = True

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        """Queue ``record`` for ``topic``; ``log_time_ns`` defaults to now (epoch ns)."""
        raise NotImplementedError

    def put_many(self, items: Sequence[Item]) -> bool:
        """Queue every ``(topic, record, log_time_ns)`` of ``items`` (a cycle's records) in one
        hand-off, or none: False when they do not all fit, each refused record counted as a
        drop. Non-blocking like :meth:`put`; the records stay together in one log file.
        This default (a sink that only has ``put``, e.g. a test's list) puts them one by one."""
        ok = True
        for topic, record, log_time_ns in items:
            ok = self.put(topic, record, log_time_ns) and ok
        return ok

    def put_many_wait(self, items: Sequence[Item], timeout_s: float | None = None) -> bool:
        """:meth:`put_many` that waits while the queue is full (see :meth:`put_wait`)."""
        return self.put_many(items)

    @property
    def dropped(self) -> int:
        raise NotImplementedError

    def close(self) -> SinkResult:
        raise NotImplementedError

    def writer_alive(self) -> bool:
        """False once the writer is known dead (then records only fill the queue and drop)."""
        return True

    def put_wait(
        self,
        topic: str,
        record: dict,
        log_time_ns: int | None = None,
        timeout_s: float | None = None,
    ) -> bool:
        """Lossless put for producers that may wait (lockstep ``hil sim``, offline tools):
        blocks while the queue is full. Never call it from a real-time loop."""
        return self.put(topic, record, log_time_ns)

    def event(self, level: str | int, message: str, *, name: str = "hil", **kw: Any) -> bool:
        """Queue a /hil/events record (foxglove.Log shape)."""
        t = time.time_ns()
        return self.put(EVENTS, schemas.event(level, message, name=name, time_ns=t, **kw), t)

    def __enter__(self) -> Sink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: the methods a sink takes records through
_PUT_METHODS = ("put", "put_many", "put_wait", "put_many_wait")


class NullSink(Sink):
    """Logging disabled: accepts and discards everything."""

    logs_frames = False

    @property
    def logs_records(self) -> bool:  # type: ignore[override]
        """False, unless a subclass takes records through a put of its own (a test's sink
        that keeps some): then it is given them."""
        cls = type(self)
        return any(getattr(cls, m) is not getattr(NullSink, m) for m in _PUT_METHODS)

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        return True

    @property
    def dropped(self) -> int:
        return 0

    def close(self) -> SinkResult:
        return SinkResult(None, True)


class ProcessSink(Sink):
    """Writer in a child process, fed through a shared-memory ring (no syscall per put).

    The writer's liveness is watched by a thread of this process that sleeps in ``poll`` on
    the writer's pidfd (no wake-up, no GIL, no cost to ``put`` while the writer runs; where
    pidfds are missing, it checks twice a second). When the writer ends before ``close()``
    (killed, SIGTERM, disk full), the thread makes the ring refuse every later put through
    its full-ring path (counted as dropped); ``close()`` adds what the writer had accepted
    but not written (the ring's ``written - durable``) and reports the log incomplete.
    """

    def __init__(
        self,
        path: Path,
        file_fd: int,
        cfg: LoggingConfig,
        metadata: dict[str, Any] | None,
        *,
        term_grace_s: float = 3.0,
        live: dict | None = None,
    ) -> None:
        self.path = path
        self._closed = False
        self._late_drops = 0
        self._result: SinkResult | None = None
        self._closing = False
        self._gone = False  # the writer ended before close() (seen by the watcher)
        self._gone_lock = threading.Lock()
        self._gone_drops = 0  # the ring's drop count when it did
        capacity = max(MIN_RING_BYTES, cfg.queue_size * RING_BYTES_PER_RECORD)
        ring_fd = create_memfd(capacity)
        parent, child = socket.socketpair()
        args = {
            "capacity": capacity,
            "max_records": cfg.queue_size,
            "compression": cfg.compression,
            "flush_interval_s": cfg.flush_interval_s,
            "metadata": _str_values(metadata or {}),
            "run_metadata": run_metadata(),
            "term_grace_s": term_grace_s,
            "path": str(path),
            "rotate_bytes": getattr(cfg, "rotate_bytes", None),
            "rotate_s": getattr(cfg, "rotate_s", None),
            "live": live,  # the live view's server (hil.mcapio.live.writer_args), or None
        }
        self._rotating = args["rotate_bytes"] is not None or args["rotate_s"] is not None
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(PROJECT_DIR), env.get("PYTHONPATH", "")) if p
        )
        fds = (file_fd, ring_fd, child.fileno())
        try:
            self._proc = subprocess.Popen(
                # -P: not the working directory first on the path (a `hil` folder there
                # would be imported); PYTHONPATH (this project first) is kept
                [sys.executable, "-P", "-m", "hil.mcapio.writer_proc", *map(str, fds)],
                pass_fds=fds,
                stdin=subprocess.DEVNULL,
                env=env,
            )
        finally:
            os.close(file_fd)
            child.close()
        self._ring = Ring(ring_fd, capacity, cfg.queue_size)
        self._ring.prefault()
        os.close(ring_fd)
        self._sock = parent
        self._buffer = b""
        try:
            parent.sendall(json.dumps(args).encode() + b"\n")
            ready = self._wait_line(WRITER_START_TIMEOUT_S, "start")
            if "key" in ready:  # the live view cannot listen: the operator's to change
                from hil.schema import ConfigError

                raise ConfigError(ready["key"], ready["value"], ready["allowed"])
            if "error" in ready:
                raise RuntimeError(f"MCAP writer process failed at start: {ready['error']}")
        except BaseException:
            self._proc.kill()
            self._proc.wait()
            parent.close()
            self._ring.close()
            with contextlib.suppress(OSError):
                if path.stat().st_size == 0:
                    path.unlink()
            raise
        self.put, self.put_many, self._frame = _producer(self._ring)  # type: ignore[method-assign]
        os.register_at_fork(after_in_child=functools.partial(_detach_in_child, weakref.ref(self)))
        self._watcher = _start_watcher(self._proc.pid, weakref.ref(self))

    def _writer_gone(self) -> None:
        """The watcher saw the writer end: refuse (and count) every later put."""
        with self._gone_lock:  # the watcher thread and writer_alive() may both see it
            if self._closing or self._gone:
                return
            self._gone_drops = self._ring._dropped
            self._ring.refuse()
            self._gone = True
        log.error("MCAP writer process %d ended before the run did: records are dropped", self.pid)

    @property
    def pid(self) -> int:
        """The writer process's pid (tests SIGSTOP/SIGKILL it)."""
        return self._proc.pid

    def put_wait(
        self,
        topic: str,
        record: dict,
        log_time_ns: int | None = None,
        timeout_s: float | None = None,
    ) -> bool:
        if self._result is not None:
            return self.put(topic, record, log_time_ns)
        return self.put_many_wait([(topic, record, log_time_ns)], timeout_s)

    def put_many_wait(self, items: Sequence[Item], timeout_s: float | None = None) -> bool:
        if self._result is not None:
            return self.put_many(items)
        if timeout_s is None and not self.writer_alive():
            timeout_s = 0.0  # nobody will ever make space
        if not items:
            return True
        payload = self._frame(items, False)  # the writer bounds a lossless producer
        return payload is not None and self._ring.push_wait(payload, len(items), timeout_s)

    def _wait_line(self, timeout_s: float, what: str) -> dict:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"MCAP writer process did not {what} within {timeout_s} s")
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(65536)
            except TimeoutError:
                continue
            if not chunk:
                code = self._proc.wait(timeout=5)
                raise RuntimeError(f"MCAP writer process exited (status {code}) during {what}")
            self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return json.loads(line)

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        self._late_drops += 1  # only reached after close()
        return False

    def put_many(self, items: Sequence[Item]) -> bool:
        self._late_drops += len(items)  # only reached after close()
        return not items

    @property
    def dropped(self) -> int:
        return self._late_drops + (self._result.dropped if self._result else self._ring.dropped)

    @property
    def queued(self) -> int:
        """Records waiting for the writer."""
        return 0 if self._closed else self._ring.depth()

    def writer_alive(self) -> bool:
        if self._result is not None or self._gone:
            return False
        if self._proc.poll() is None:
            return True
        self._writer_gone()  # seen here before the watcher: refuse from now on, as it would
        return False

    def close(self, timeout_s: float = WRITER_CLOSE_TIMEOUT_S) -> SinkResult:
        if self._result is not None:
            return self._result
        gone_before = self._gone or self._proc.poll() is not None
        self._closing = True
        self._closed = True
        del self.put, self.put_many  # back to the class's: count late drops
        error = ""
        summary: dict = {}
        with contextlib.suppress(OSError):  # a writer that finished on its own (SIGTERM)
            self._sock.sendall(b'{"op": "close"}\n')  # has left its summary on the socket
        try:
            summary = self._wait_line(timeout_s, "finish")
        except (OSError, TimeoutError, RuntimeError, ValueError) as exc:
            error = f"{type(exc).__name__}: {exc}"
        try:
            code = self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            code = self._proc.wait()
        self._watcher.join(timeout=5)
        ring = self._ring
        # accepted but never written (the writer died first), and refused after it died
        unwritten = max(0, ring.written - ring.durable)
        dropped = ring.dropped + unwritten
        lost = unwritten + (ring.dropped - self._gone_drops if self._gone else 0)
        how = _exit_how(code)
        if summary.get("error"):
            error = f"MCAP writer process failed ({summary['error']}); {lost} records lost"
        elif error or code != 0:
            error = (
                f"MCAP writer process exited ({how}) before the log was closed; {lost} records lost"
            )
        elif gone_before and lost:
            reason = summary.get("close_reason", "?")
            error = (
                f"MCAP writer process ended before the run did ({how}, {reason}); "
                f"{lost} records put after it were lost"
            )
        parts = self._parts(summary, ring.parts)
        self._sock.close()
        ring.close()
        self._result = SinkResult(
            self.path,
            complete=not error,
            records_written=summary.get("records_written", 0),
            dropped=dropped,
            counts=summary.get("counts", {}),
            bytes=summary.get("bytes", 0),
            error=error,
            writer_cpu_s=summary.get("writer_cpu_s", 0.0),
            lost=lost,
            parts=parts,
        )
        if error:
            log.warning("MCAP log %s is unfinished (%s); `hil log recover` it", self.path, error)
        return self._result

    def _parts(self, summary: dict, opened: int) -> list[Path]:
        """The run's files: from the writer's summary, or (it died) the count it published."""
        if not self._rotating or self.path is None:
            return [self.path] if self.path is not None else []
        if summary.get("parts"):
            return [Path(p) for p in summary["parts"]]
        n = max(1, opened)  # a part created just before the kill may not be counted yet
        while part_path(self.path, n).exists():
            n += 1
        return [part_path(self.path, k) for k in range(n)]


def _producer(ring: Ring):
    """``put``, ``put_many`` and ``frame`` bound to ``ring``: every call's records in one
    frame (one CRC, one copy). ``frame(items, batch)`` is that frame's payload, or None
    (each record counted as a drop):

    * ``batch`` (``put``/``put_many``, the real-time loop's calls): one ``orjson.dumps`` of
      the whole batch in the caller's thread (:mod:`hil.mcapio.handoff`), the least work
      for the loop; the writer process then cuts out each record's JSON;
    * otherwise (``put_many_wait``: lockstep ``hil sim``, offline tools, which wait for the
      writer anyway), each record encoded here by ``schemas.encode`` and the list pickled:
      about 30 % more work for the producer, 35-40 % less for the writer, which is what
      bounds a fast simulation (bench/bench_writer.py).

    Both give the same bytes in the file; a batch that JSON cannot carry exactly takes the
    second way too."""
    push, count_drops = ring.push, ring.count_drops
    encode, dumps, time_ns = schemas.encode, pickle.dumps, time.time_ns
    encode_batch = handoff.encode_batch

    def put(topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        return put_many(((topic, record, log_time_ns),))

    def frame(items: Sequence[Item], batch: bool = True) -> bytes | None:
        now = time_ns()
        try:
            data = encode_batch(items, now) if batch else None
            if data is not None:
                return data
            return dumps([(tp, now if t is None else t, encode(r)) for tp, r, t in items], 5)
        except Exception:  # a log record must never raise into the control loop
            count_drops(len(items))
            return None

    def put_many(items: Sequence[Item]) -> bool:
        if not items:
            return True
        payload = frame(items)
        return payload is not None and push(payload, len(items))

    return put, put_many, frame


def _exit_how(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"status {code}"


def _start_watcher(pid: int, ref: weakref.ref) -> threading.Thread:
    """A thread that tells the sink when writer ``pid`` ends (see :class:`ProcessSink`)."""
    try:
        pidfd: int | None = os.pidfd_open(pid)
    except (AttributeError, OSError):
        pidfd = None

    def watch() -> None:
        try:
            if pidfd is not None:
                select.select([pidfd], [], [])  # readable once the process has exited
            else:
                flags = os.WEXITED | os.WNOHANG | os.WNOWAIT  # never reaps (Popen does)
                while os.waitid(os.P_PID, pid, flags) is None:
                    time.sleep(0.5)
        except (OSError, ValueError):
            pass  # ChildProcessError: already reaped, so gone
        finally:
            if pidfd is not None:
                os.close(pidfd)
        sink = ref()
        if sink is not None:
            sink._writer_gone()

    old = threading.stack_size()
    threading.stack_size(256 << 10)  # it only waits: no 8 MB stack for mlockall to pin
    try:
        t = threading.Thread(target=watch, name="hil-mcaplog-watch", daemon=True)
        t.start()
    finally:
        threading.stack_size(old)
    return t


def _detach_in_child(ref: weakref.ref) -> None:
    """A fork of the producer must not write into the ring (one producer only) nor hold the
    control socket open (the writer sees the producer's death as that socket's EOF)."""
    sink = ref()
    if sink is None or sink._result is not None:
        return
    sink._sock.close()
    sink._result = SinkResult(sink.path, False, error="forked child: not the producer")
    if "put" in sink.__dict__:
        del sink.put, sink.put_many


class ThreadSink(Sink):
    """Writer in a thread of this process (simpler; its serialisation competes for the GIL).

    The queue holds frames (each ``put``'s or ``put_many``'s records, as lists); its depth
    in records is ``_in - _out``, each counter written by one thread only.
    """

    def __init__(self, path: Path, file_fd: int, cfg: LoggingConfig, metadata: dict | None) -> None:
        self.path = path
        self._maxlen = cfg.queue_size
        self._queue: collections.deque = collections.deque()
        self._in = self._out = 0  # records queued (producer) and taken (writer thread)
        self._dropped = 0
        self._stop = threading.Event()
        self._error = ""
        self._cpu_s = self._cpu0 = 0.0
        self._result: SinkResult | None = None
        self._pump = _open_in_process(path, file_fd, cfg, metadata, "thread", lambda: self._dropped)
        self._thread = threading.Thread(target=self._run, name="hil-mcaplog", daemon=True)
        self._thread.start()

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        return self.put_many(((topic, record, log_time_ns),))

    def put_many(self, items: Sequence[Item]) -> bool:
        k = len(items)
        if self._in + k - self._out > self._maxlen or self._result is not None:
            self._dropped += k
            return False
        now = time.time_ns()
        self._queue.append([(tp, now if t is None else t, r) for tp, r, t in items])
        self._in += k
        return True

    @property
    def dropped(self) -> int:
        return self._dropped

    @property
    def queued(self) -> int:
        return self._in - self._out

    def put_wait(
        self,
        topic: str,
        record: dict,
        log_time_ns: int | None = None,
        timeout_s: float | None = None,
    ) -> bool:
        return self.put_many_wait(((topic, record, log_time_ns),), timeout_s)

    def put_many_wait(self, items: Sequence[Item], timeout_s: float | None = None) -> bool:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        k = len(items)
        while (
            self._in + k - self._out > self._maxlen
            and self._result is None
            and self._thread.is_alive()
        ):
            if deadline is not None and time.monotonic() >= deadline:
                break
            time.sleep(0.0005)
        return self.put_many(items)

    def _run(self) -> None:
        with contextlib.suppress(AttributeError, OSError):  # this thread only (tid 0)
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        self._cpu0 = time.thread_time()
        try:
            self._loop()
        except Exception as exc:  # e.g. disk full: keep the error for close()
            self._error = f"{type(exc).__name__}: {exc}"
            self._maxlen = 0  # every later put is refused and counted as dropped
            log.error("MCAP writer thread failed: %s", self._error)

    def _loop(self) -> None:
        q = self._queue
        pump = self._pump
        while True:
            n = 0
            while q and n < 4096:
                items = q.popleft()
                pump.handle_frame(items)
                self._out += len(items)
                n += len(items)
            pump.idle()
            if not n:
                if self._stop.is_set() and not q:
                    return
                self._stop.wait(0.005)
            self._cpu_s = time.thread_time() - self._cpu0

    def close(self) -> SinkResult:
        if self._result is not None:
            return self._result
        self._stop.set()
        self._thread.join()
        summary: dict = {}
        if not self._error:
            try:
                summary = self._pump.finish({"close_reason": "close"})
            except Exception as exc:
                self._error = f"{type(exc).__name__}: {exc}"
        try:
            self._pump.mf.close_stream()
        except OSError as exc:
            self._error = self._error or f"{type(exc).__name__}: {exc}"
        lost = self._in - self._out  # queued and never written (the thread failed)
        if self._error:
            self._error += f"; {lost} queued records lost"
        self._result = SinkResult(
            self.path,
            not self._error,
            records_written=summary.get("records_written", self._pump.written),
            dropped=self._dropped + lost,
            lost=lost,
            counts=summary.get("counts", self._pump.counts),
            bytes=summary.get("bytes", 0),
            error=self._error,
            writer_cpu_s=self._cpu_s,
            parts=self._pump.paths,
        )
        if self._error:
            log.warning(
                "MCAP log %s is unfinished (%s); `hil log recover` it", self.path, self._error
            )
        return self._result

    def writer_alive(self) -> bool:
        return self._result is None and self._thread.is_alive()


class InlineSink(Sink):
    """Serialise and write in the caller's thread: the benchmark's baseline, and offline tools."""

    def __init__(self, path: Path, file_fd: int, cfg: LoggingConfig, metadata: dict | None) -> None:
        self.path = path
        self._pump = _open_in_process(path, file_fd, cfg, metadata, "inline", lambda: 0)
        self._result: SinkResult | None = None

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        return self.put_many(((topic, record, log_time_ns),))

    def put_many(self, items: Sequence[Item]) -> bool:
        if self._result is not None:
            return False
        now = time.time_ns()
        self._pump.handle_frame([(tp, now if t is None else t, r) for tp, r, t in items])
        return True

    @property
    def dropped(self) -> int:
        return 0

    def close(self) -> SinkResult:
        if self._result is None:
            summary = self._pump.finish({"close_reason": "close"})
            self._result = SinkResult(
                self.path,
                True,
                summary["records_written"],
                0,
                summary["counts"],
                summary["bytes"],
                parts=self._pump.paths,
            )
        return self._result


SINKS = {"process": ProcessSink, "thread": ThreadSink, "inline": InlineSink}


class NoFramesSink(Sink):
    """``logging.frames: false``: /can/rx and /can/tx records are accepted and not logged."""

    logs_frames = False

    def __init__(self, inner: Sink) -> None:
        self._inner = inner
        self.path = inner.path
        self._put = inner.put

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        if topic in FRAME_TOPICS:
            return True
        return self._put(topic, record, log_time_ns)

    def put_many(self, items: Sequence[Item]) -> bool:
        return self._inner.put_many([it for it in items if it[0] not in FRAME_TOPICS])

    def put_many_wait(self, items: Sequence[Item], timeout_s: float | None = None) -> bool:
        kept = [it for it in items if it[0] not in FRAME_TOPICS]
        return self._inner.put_many_wait(kept, timeout_s)

    @property
    def dropped(self) -> int:
        return self._inner.dropped

    def close(self) -> SinkResult:
        return self._inner.close()

    def writer_alive(self) -> bool:
        return self._inner.writer_alive()

    def put_wait(
        self,
        topic: str,
        record: dict,
        log_time_ns: int | None = None,
        timeout_s: float | None = None,
    ) -> bool:
        if topic in FRAME_TOPICS:
            return True
        return self._inner.put_wait(topic, record, log_time_ns, timeout_s)

    def __getattr__(self, name: str) -> Any:  # pid, queued, ...
        return getattr(self._inner, name)


def _str_values(d: dict[str, Any]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, default=str) for k, v in d.items()}


def log_file_name(run_name: str | None, when_ns: int | None = None) -> str:
    """``<run_name>_<UTC yyyymmddThhmmss>Z.mcap`` (microseconds keep quick reruns apart)."""
    t = time.time_ns() if when_ns is None else when_ns
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(t // 1_000_000_000))
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in (run_name or "run"))
    return f"{safe}_{stamp}.{(t // 1000) % 1_000_000:06d}Z.mcap"


def create_log_file(
    path_or_dir: str | Path, run_name: str | None, *, rotated: bool = False
) -> tuple[Path, int]:
    """Create the run's file exclusively (never overwrite); returns its path and an open fd.

    A path ending in ``.mcap`` is used as given (and refused if it exists); anything else is
    a folder (created) in which a fresh name is chosen. ``rotated``: the name of the first
    part, ``...-part000.mcap`` (:mod:`hil.mcapio.parts`).
    """
    from hil.schema import ConfigError

    target = Path(path_or_dir)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
    if rotated and target.suffix == ".mcap":
        target = target.with_name(first_part_name(target.name))
    try:
        return _create_exclusive(target, run_name, rotated, flags)
    except FileExistsError:
        raise ConfigError(
            "logging.dir", str(target), "exists; logs are never overwritten"
        ) from None
    except NotADirectoryError:
        raise ConfigError(
            "logging.dir", str(target), "is not a folder (or a part of its path is not)"
        ) from None
    except OSError as exc:  # read-only, permission, a file where the folder should be
        raise _unusable_log_dir(target, exc) from None


def _unusable_log_dir(target: str | Path, exc: OSError) -> ValueError:
    """The config error (status 2, naming logging.dir) for a log folder the OS refuses:
    read-only, no permission, a file in its path, a name too long."""
    from hil.schema import ConfigError

    why = exc.strerror or type(exc).__name__
    return ConfigError("logging.dir", str(target), f"cannot create the log there: {why}")


def _create_exclusive(target: Path, run_name: str | None, rotated: bool, flags: int):
    from hil.schema import ConfigError

    if target.suffix == ".mcap":
        target.parent.mkdir(parents=True, exist_ok=True)
        return target, os.open(target, flags, 0o640)
    if target.exists() and not target.is_dir():
        raise NotADirectoryError(str(target))
    target.mkdir(parents=True, exist_ok=True)
    base = log_file_name(run_name)
    for i in range(1000):
        name = base if i == 0 else base.replace(".mcap", f"-{i}.mcap")
        path = target / (first_part_name(name) if rotated else name)
        try:
            return path, os.open(path, flags, 0o640)
        except FileExistsError:
            continue
    raise ConfigError("logging.dir", str(target), "no free log file name (1000 tries)")


def expected_log_bytes(duration_s: float, period_s: float = 0.001, frames: bool = True) -> int:
    """Expected file size of a run, with :data:`SPACE_MARGIN` (measured per-cycle sizes)."""
    per_cycle = BYTES_PER_CYCLE_WITH_FRAMES if frames else BYTES_PER_CYCLE_NO_FRAMES
    return int(duration_s / period_s * per_cycle * SPACE_MARGIN) + (1 << 20)


def check_free_space(
    directory: str | Path, duration_s: float, period_s: float = 0.001, frames: bool = True
) -> int:
    """Refuse (ConfigError) a run whose log cannot fit on the disk; returns the bytes needed."""
    from hil.schema import ConfigError

    need = expected_log_bytes(duration_s, period_s, frames)
    d = Path(directory)
    probe = d if d.suffix != ".mcap" else d.parent
    try:
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        free = shutil.disk_usage(probe).free
    except OSError as exc:  # e.g. a name too long: stat refuses it as mkdir would
        raise _unusable_log_dir(directory, exc) from None
    if free < need:
        raise ConfigError(
            "logging.dir",
            str(directory),
            f"has {free / 1e6:.1f} MB free but a {duration_s:g} s run at {1 / period_s:g} Hz "
            f"needs about {need / 1e6:.1f} MB of log; free space, log elsewhere, or shorten duration_s",
        )
    return need


def open_sink(
    path_or_dir: str | Path | None,
    logging_cfg: LoggingConfig,
    *,
    metadata: dict | None = None,
    run_name: str | None = None,
    duration_s: float | None = None,
    period_s: float = 0.001,
    writer: str | None = None,
    live: dict | None = None,
) -> Sink:
    """Open the run's log. ``path_or_dir`` None means ``logging_cfg.dir``.

    With ``duration_s``, free disk space is checked first (ConfigError when it cannot fit).
    ``writer`` overrides ``logging_cfg.writer`` ('process', 'thread' or 'inline').
    ``live``: the writer process also serves the live view (:mod:`hil.mcapio.live`).
    """
    if not logging_cfg.enabled:
        return NullSink()
    target = Path(logging_cfg.dir if path_or_dir is None else path_or_dir)
    if duration_s is not None:
        check_free_space(target, duration_s, period_s, logging_cfg.frames)
    kind = writer or getattr(logging_cfg, "writer", "process")
    try:
        cls = SINKS[kind]
    except KeyError:
        from hil.schema import ConfigError

        raise ConfigError("logging.writer", kind, f"must be one of {sorted(SINKS)}") from None
    if live is not None and cls is not ProcessSink:
        from hil.schema import ConfigError

        raise ConfigError(
            "logging.writer", kind, "--live is served by the writer process: use process"
        )
    rotated = rotation_for(Path("x-part000.mcap"), logging_cfg) is not None
    path, fd = create_log_file(target, run_name, rotated=rotated)
    sink = cls(path, fd, logging_cfg, metadata, **({"live": live} if live else {}))
    return sink if logging_cfg.frames else NoFramesSink(sink)


def _open_in_process(
    path: Path,
    file_fd: int,
    cfg: LoggingConfig,
    metadata: dict | None,
    writer: str,
    dropped: Callable[[], int],
) -> Pump:
    """The pump (and its first MCAP file) for a writer that runs in this process."""
    from hil.mcapio.pump import Pump

    stream = os.fdopen(file_fd, "wb", buffering=1 << 20)
    meta: dict[str, dict] = {"hil": {**run_metadata(), "writer": writer}}
    if metadata:
        meta["run"] = _str_values(metadata)
    spec = FileSpec(cfg.compression, cfg.flush_interval_s, meta)
    rotation = rotation_for(path, cfg)
    mf = spec.open(stream, rotation.part_record() if rotation else None)
    return Pump(mf, dropped, rotation=rotation, spec=spec)
