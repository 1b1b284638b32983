"""The control socket's own costs (hil/daemon/ctl.py), off any loop.

1. A `status` round trip over a real Unix socket (client write, server thread, handler,
   reply) against calling the handler directly: what the socket and JSON add.
2. Validating requests on the connection thread: a 64-entry `set` and a 10 000-step
   `profile`, against a `status` line (a `reload`'s text is loaded by the handler). These
   run while holding the GIL; the loop-timing benchmark (ctl polled at 20 Hz against none) is the
   daemon's, once the server is wired in.
"""

from __future__ import annotations

import json
import socket
import tempfile
from pathlib import Path

from bench.harness import compare, compare_runs, report
from hil.daemon.ctl import CtlServer, parse_request

STATUS = {"ok": True, "state": "running", "cause": None, "cycles": 123456, "stats": {}}


def _handler(_req) -> dict:
    return STATUS


def _line(request: dict) -> bytes:
    return json.dumps(request).encode()


def main() -> None:
    status_line = _line({"cmd": "status"})
    set_line = _line({"cmd": "set", "values": {f"controller.k{i}": 0.5 for i in range(64)}})
    steps = [[i * 0.01, (i % 7) * 10.0] for i in range(10_000)]
    profile_line = _line({"cmd": "profile", "setpoint": {"steps": steps}})
    comparisons = []
    with (
        tempfile.TemporaryDirectory(prefix="ctlbench", dir="/tmp") as folder,
        CtlServer(Path(folder) / "c.sock", _handler) as srv,
    ):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(str(srv.path))
        reader = sock.makefile("rb")

        def round_trip() -> None:
            sock.sendall(status_line + b"\n")
            reader.readline()

        comparisons.append(
            compare(
                "status over the socket",
                round_trip,
                "handler called directly",
                lambda: _handler(None),
                calls_per_round=500,
                rounds=6,
            )
        )
        reader.close()
        sock.close()
    status = lambda: parse_request(status_line)  # noqa: E731
    comparisons.append(
        compare(
            "parse set (64 values)",
            lambda: parse_request(set_line),
            "parse status",
            status,
            calls_per_round=200,
            rounds=5,
        )
    )
    comparisons.append(
        compare_runs(
            "parse profile (10 000 steps)",
            lambda: parse_request(profile_line),
            "parse status",
            status,
            rounds=5,
        )
    )
    report("ctl", comparisons)


if __name__ == "__main__":
    main()
