"""The writer process: ``python -m hil.mcapio.writer_proc FILE_FD RING_FD CTL_FD``.

Started by :class:`hil.mcapio.sink.ProcessSink` with the log file (already created by the
parent, so path errors surface there), the shared ring and a control socket, whose first
line carries its arguments (JSON). It polls the
ring, sleeping on the control socket between batches; a ``close`` line or the socket's EOF
(the parent died, even by SIGKILL) makes it drain the ring and finish a valid file. SIGINT
is ignored (a terminal's Ctrl-C is the parent's to handle); SIGTERM finishes the file within
a few seconds even if the parent never closes. It drops a real-time scheduling policy and CPU pinning inherited from
the daemon (SCHED_OTHER, all CPUs), so it never competes with the loop.

It is started with ``python -P`` (the working directory is not on its import path: a ``hil``
folder where the run was started is never imported). After each flush it publishes in the
ring how many records are on disk, so the producer can count what a killed writer lost,
and, with rotation, how many part files it has opened (:mod:`hil.mcapio.parts`).
Free space is rechecked once a second (a warning event when low); a write error (disk full)
sends ``{"error": ...}`` on the control socket and exits with status 1, without a traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from hil.mcapio.parts import FileSpec, Rotation
from hil.mcapio.ring import Ring

if TYPE_CHECKING:
    from hil.mcapio.live import LiveServer
    from hil.mcapio.pump import Pump

IDLE_S = 0.005  # sleep between empty polls of the ring
TERM_GRACE_S = 3.0
SPACE_CHECK_S = 1.0  # free space on the log's file system rechecked at most this often
LOW_SPACE_BYTES = 16 << 20  # below this: a /hil/events warning


def normal_scheduling() -> None:
    """Drop a real-time policy and CPU pinning inherited from the daemon: the writer must
    never preempt the loop, and should run on whichever core is free."""
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def _read_line(ctl: socket.socket) -> bytes:
    data = b""
    while not data.endswith(b"\n"):
        chunk = ctl.recv(65536)
        if not chunk:
            raise SystemExit("hil.mcapio.writer_proc: control socket closed before the arguments")
        data += chunk
    return data


def main(argv: list[str]) -> int:
    from hil.mcapio.pump import Pump  # here: the loop imports this module for its constants

    file_fd, ring_fd, ctl_fd = (int(a) for a in argv[:3])
    ctl = socket.socket(fileno=ctl_fd)
    args = json.loads(_read_line(ctl))  # not on the command line: ps shows no run metadata
    normal_scheduling()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    term_at: list[float] = []
    grace_s = float(args.get("term_grace_s", TERM_GRACE_S))
    signal.signal(signal.SIGTERM, lambda *_: term_at.append(time.monotonic() + grace_s))

    # before the file gets its header: a port that cannot be listened on leaves the file empty
    # (the producer removes it); the server's threads start with normal scheduling
    live = _start_live(ctl, args.get("live"))
    ring = Ring(ring_fd, args["capacity"], args["max_records"])
    os.close(ring_fd)
    stream = os.fdopen(file_fd, "wb", buffering=1 << 20)
    # the run metadata (versions, host, git) was gathered by the producer: no numpy import here
    meta = {"hil": {**args.get("run_metadata", {}), "writer": "process"}}
    if args.get("metadata"):
        meta["run"] = args["metadata"]
    pump: Pump | None = None
    try:
        spec = FileSpec(args["compression"], args["flush_interval_s"], meta)
        rotation = _rotation(args)
        mf = spec.open(stream, rotation.part_record() if rotation else None)
        pump = Pump(
            mf,
            lambda: ring.dropped,
            rotation=rotation,
            spec=spec,
            on_part=ring.set_parts,
        )
        mf.on_flush = lambda: ring.set_durable(pump.handled)  # the producer counts what is lost
        handle = _frame_handler(pump, live, args.get("live"))
        cpu0 = time.process_time()  # start-up (imports, metadata) is not the writer's load
        ctl.sendall(b'{"ready": true}\n')  # header and metadata are on disk: a valid MCAP prefix
        space = _SpaceCheck(os.dup(file_fd), int(args.get("low_space_bytes", LOW_SPACE_BYTES)))
        reason = _serve(ctl, ring, pump, handle, term_at, space)
        while ring.drain_frames(handle, limit=1 << 30):
            pass
        summary = pump.finish({"close_reason": reason})  # closes the last part's stream
        ring.set_durable(pump.handled)
        if live is not None:
            live.stop()
            summary["live_published"], summary["live_errors"] = live.published, live.errors
    except OSError as exc:  # disk full, I/O error: the file cannot be finished
        error = f"{type(exc).__name__}: {exc}"
        print(
            f"hil.mcapio.writer_proc: log write failed, file unfinished: {error}", file=sys.stderr
        )
        with contextlib.suppress(OSError):
            ctl.sendall(
                json.dumps(
                    {"error": error, "records_written": pump.written if pump else 0}
                ).encode()
                + b"\n"
            )
        os._exit(1)  # no flush of a stream that cannot be written (no second error)
    summary["writer_cpu_s"] = time.process_time() - cpu0
    with contextlib.suppress(OSError):
        ctl.sendall(json.dumps(summary).encode() + b"\n")
    return 0


def _start_live(ctl: socket.socket, live: dict | None) -> LiveServer | None:
    """The live view's server (:mod:`hil.mcapio.live`) when the producer asked for one. One
    that cannot listen is an error at start naming the key to change (the producer exits 2):
    sent on the control socket, then exit 1."""
    if live is None:
        return None
    from hil.mcapio.live import start_from_args
    from hil.schema import ConfigError

    try:
        return start_from_args(live)
    except ConfigError as exc:
        error = {"error": str(exc), "key": exc.key_path, "value": exc.value, "allowed": exc.allowed}
        ctl.sendall(json.dumps(error).encode() + b"\n")
        os._exit(1)


def _frame_handler(
    pump: Pump, live: LiveServer | None, live_args: dict | None
) -> Callable[[list], None]:
    """What each frame of the ring goes to: the file, then the live view (its address
    announced in the log's events first: a warning when it is not loopback)."""
    if live is None or live_args is None:
        return pump.handle_frame
    from hil.mcapio.live import announcement
    from hil.mcapio.schemas import event
    from hil.mcapio.topics import EVENTS

    t = time.time_ns()
    level = "info" if live_args["loopback"] else "warning"
    pump.mf.write(EVENTS, event(level, announcement(live_args), name="hil.live", time_ns=t), t)
    return live.tee(pump.handle_frame)


def _serve(
    ctl: socket.socket,
    ring: Ring,
    pump: Pump,
    handle: Callable[[list], None],
    term_at: list,
    space: _SpaceCheck,
) -> str:
    """Write what the ring brings (``handle``: to the file, and the live view) until close,
    the producer's death or SIGTERM; the reason."""
    mf = pump.mf
    while True:
        if term_at and time.monotonic() >= term_at[0]:
            return "sigterm"
        n = ring.drain_frames(handle)
        pump.idle()
        space.check(pump)
        if n:
            continue
        due = mf.seconds_to_flush()
        timeout = IDLE_S if due is None else min(IDLE_S, due)
        try:
            readable, _, _ = select.select([ctl], [], [], timeout)
        except InterruptedError:
            continue
        if readable:
            try:
                line = ctl.recv(4096)
            except OSError:
                line = b""
            if not line:
                return "parent gone"
            if b"close" in line:
                return "close"


def _rotation(args: dict) -> Rotation | None:
    """The rotation the producer asked for (``path``: the first part), or None."""
    rb, rs = args.get("rotate_bytes"), args.get("rotate_s")
    if rb is None and rs is None:
        return None
    return Rotation(Path(args["path"]), rotate_bytes=rb, rotate_s=rs)


class _SpaceCheck:
    """Free space on the log's file system, rechecked at most once a second (one fstatvfs);
    a warning event when it falls below ``low_bytes`` (again after it recovered)."""

    def __init__(self, fd: int, low_bytes: int) -> None:
        self.fd = fd
        self.low_bytes = low_bytes
        self.next_at = 0.0
        self.warned = False

    def check(self, pump: Pump) -> None:
        now = time.monotonic()
        if now < self.next_at:
            return
        self.next_at = now + SPACE_CHECK_S
        try:
            st = os.fstatvfs(self.fd)
        except OSError:
            return
        free = st.f_bavail * st.f_frsize
        if free < self.low_bytes and not self.warned:
            self.warned = True
            pump.disk_space_event(free)
        elif free >= 2 * self.low_bytes:
            self.warned = False


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
