"""Does `hil ctl` traffic move the loop's timing? (issue: the socket is served off the loop)

`hil sim --wall-clock` (the daemon's loop at 1 kHz on CLOCK_MONOTONIC, the control socket
on) runs for ROUNDS rounds of ROUND_S seconds, alternating: `status` polled at 20 Hz over
one connection, then no ctl traffic. Each cycle's wake lateness comes from the run's own
log (/hil/cycle ``lateness_us``, ``t_wake_ns`` on the same clock as the rounds' bounds).
Printed per kind of round: the median lateness and the count of cycles woken more than
0.5 ms late, and the ratio polled / quiet of both.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import format_machine

ROUNDS = 6
ROUND_S = 4.0
POLL_HZ = 20.0
LATE_US = 500.0
ROOT = Path(__file__).resolve().parent.parent


def _rounds(sock: Path) -> list[tuple[str, int, int]]:
    from hil.commands.ctl import CtlClient

    bounds = []
    with CtlClient(sock, timeout_s=10.0) as c:
        for i in range(ROUNDS):
            kind = "polled" if i % 2 == 0 else "quiet"
            t0 = time.monotonic_ns()
            end = time.monotonic() + ROUND_S
            while time.monotonic() < end:
                if kind == "polled":
                    c.request({"cmd": "status"})
                time.sleep(1.0 / POLL_HZ)
            bounds.append((kind, t0, time.monotonic_ns()))
        c.request({"cmd": "shutdown"})
    return bounds


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        sock = Path(tmp) / "ctl.sock"
        cmd = [sys.executable, "-m", "hil", "sim", "--wall-clock", "--arm", "--ctl-socket"]
        cmd += [str(sock), "--duration", "600", "--json", "-q", "--log-dir", tmp]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        while not sock.exists():
            time.sleep(0.05)
        time.sleep(1.0)  # past the start
        bounds = _rounds(sock)
        out, _ = proc.communicate(timeout=120)
        log = json.loads(out)["log"]
        from hil.mcapio import LogReader

        cycles = list(LogReader(log).records("/hil/cycle"))
    wake = np.array([c["t_wake_ns"] for c in cycles], dtype=np.int64)
    late = np.array([c["lateness_us"] for c in cycles])
    rows = {}
    for kind in ("polled", "quiet"):
        sel = np.zeros(len(cycles), dtype=bool)
        for k, t0, t1 in bounds:
            if k == kind:
                sel |= (wake >= t0) & (wake < t1)
        rows[kind] = (int(sel.sum()), float(np.median(late[sel])), int((late[sel] > LATE_US).sum()))
    print(format_machine())
    print(f"{'rounds':8} {'cycles':>8} {'median lateness us':>20} {'> 0.5 ms late':>14}")
    for kind, (n, med, n_late) in rows.items():
        print(f"{kind:8} {n:8d} {med:20.1f} {n_late:14d}")
    (n_p, m_p, l_p), (n_q, m_q, l_q) = rows["polled"], rows["quiet"]
    print(
        f"ratio polled/quiet: median lateness {m_p / m_q:.2f}, late cycles per cycle "
        f"{(l_p / n_p) / (l_q / n_q) if l_q else float('nan'):.2f} ({l_p} vs {l_q})"
    )


if __name__ == "__main__":
    main()
