"""What a test's child process needs before exec to be stopped by the signals it is sent."""

from __future__ import annotations

import signal


def default_stop_signals() -> None:
    """In a child before exec: SIGINT/SIGTERM at their defaults, unblocked (a suite run in the
    background, ``make test &`` or nohup, ignores SIGINT, and exec keeps SIG_IGN: a Python
    child then never raises KeyboardInterrupt)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))
