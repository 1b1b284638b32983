"""systemd's sd_notify protocol, without a dependency: readiness, status and the watchdog.

Under ``Type=notify`` systemd passes ``$NOTIFY_SOCKET`` (a path, or ``@name`` for an abstract
socket) and, with ``WatchdogSec=``, ``$WATCHDOG_USEC`` (and ``$WATCHDOG_PID``, the pid it is
meant for). Each message is one datagram of ``KEY=VALUE`` lines. The loop calls
:meth:`Notifier.watchdog` every cycle: a loop that stalls stops feeding the watchdog and
systemd restarts the service (the rig's own command watchdog zeroes its input meanwhile).

Nothing here may disturb the loop: the socket is non-blocking, a failed send is recorded
(:meth:`Notifier.last_error`, :meth:`Notifier.take_error`) and never raised, and
:meth:`Notifier.watchdog` costs one comparison when the next ping is not due.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping

#: systemd reads at most this much of one datagram (NOTIFY_BUFFER_MAX, src/core/manager.c)
MAX_MESSAGE_BYTES = 4096
#: a STATUS= line is cut to this many characters (systemd shows one line; keeps the datagram small)
MAX_STATUS_CHARS = 400


def notify_address(value: str) -> str | bytes:
    """``$NOTIFY_SOCKET`` as an AF_UNIX address: ``@name`` is the abstract ``\\0name``."""
    if value.startswith("@"):
        return b"\0" + os.fsencode(value[1:])
    if value.startswith("/"):
        return value
    raise ValueError(
        f"NOTIFY_SOCKET = {value!r}: only a path (/...) or an abstract name (@...) is supported"
    )


def watchdog_interval(environ: Mapping[str, str], pid: int) -> float | None:
    """The watchdog timeout in s from ``WATCHDOG_USEC`` (None when unset, not a positive
    integer, or meant for another pid per ``WATCHDOG_PID``), as sd_watchdog_enabled reads it."""
    usec = environ.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) <= 0:
        return None
    target = environ.get("WATCHDOG_PID", "")
    if target and (not target.isdigit() or int(target) != pid):
        return None
    return int(usec) / 1e6


class Notifier:
    """sd_notify to ``environ['NOTIFY_SOCKET']``; every method is a no-op when it is unset.

    ``pid`` is this process's id (WATCHDOG_PID is compared to it); tests pass their own.
    """

    def __init__(self, environ: Mapping[str, str] | None = None, pid: int | None = None) -> None:
        env = os.environ if environ is None else environ
        self._pid = os.getpid() if pid is None else pid
        self._address: str | bytes | None = None
        self._sock: socket.socket | None = None
        self._last_error: str | None = None
        self._error_pending = False
        self.errors = 0
        self.sent = 0
        self._status: str | None = None
        self._next_ping_s = float("-inf")
        value = env.get("NOTIFY_SOCKET", "")
        if value:
            try:
                self._address = notify_address(value)
            except ValueError as exc:
                self._record(str(exc))
        interval = watchdog_interval(env, self._pid) if self._address is not None else None
        self.watchdog_interval_s = interval
        #: pings every half interval, as sd_watchdog_enabled(3) recommends
        self._ping_every_s = interval / 2 if interval is not None else None

    @property
    def enabled(self) -> bool:
        """True when there is a socket to notify (a service started with Type=notify)."""
        return self._address is not None

    def ready(self, status: str | None = None) -> bool:
        """READY=1 (systemd's start-up is complete), with the status line if given."""
        lines = ["READY=1"]
        if status is not None:
            status = _one_line(status)
            self._status = status
            lines.append(f"STATUS={status}")
        return self._send("\n".join(lines))

    def status(self, line: str) -> bool:
        """STATUS=line, sent only when it differs from the last one sent; True when sent."""
        line = _one_line(line)
        if line == self._status:
            return False
        self._status = line
        return self._send(f"STATUS={line}")

    def watchdog(self, now_s: float) -> bool:
        """WATCHDOG=1 when half the watchdog interval has passed since the last ping (``now_s``
        on any monotonic clock, the loop's own); True when a ping was sent."""
        if self._ping_every_s is None or now_s < self._next_ping_s:
            return False
        self._next_ping_s = now_s + self._ping_every_s
        return self._send("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1: the service is shutting down (the ramp to zero, then the log)."""
        lines = ["STOPPING=1"]
        if status is not None:
            self._status = _one_line(status)
            lines.append(f"STATUS={self._status}")
        return self._send("\n".join(lines))

    def last_error(self) -> str | None:
        """The last send error (or the bad NOTIFY_SOCKET), None when there was none."""
        return self._last_error

    def take_error(self) -> str | None:
        """The last error if it was not taken yet: the loop logs it once as an event, not once
        per cycle; later failures make it pending again."""
        if not self._error_pending:
            return None
        self._error_pending = False
        return self._last_error

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _send(self, message: str) -> bool:
        if self._address is None:
            return False
        data = message.encode("utf-8", "replace")[:MAX_MESSAGE_BYTES]
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)  # a full receiver queue must not stall the loop
            self._sock.sendto(data, self._address)
        except OSError as exc:
            self._record(f"sd_notify to {self._address!r} failed: {exc}")
            return False
        self.sent += 1
        return True

    def _record(self, error: str) -> None:
        self.errors += 1
        self._last_error = error
        self._error_pending = True


def _one_line(text: str) -> str:
    """STATUS= is one line: newlines would start new assignments in the datagram."""
    return " ".join(text.split())[:MAX_STATUS_CHARS]
