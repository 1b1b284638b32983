"""A soak of the operated daemon (`make soak`): hours of `hil sim --wall-clock`, watched.

Runs the embedded default (or CONFIG) paced by the wall clock with its control socket,
armed, for SOAK_S seconds (default 600), changing the setpoint every 30 s through
`hil ctl`, polling `status` once a second and reading the daemon's resident memory
(/proc/PID/status VmRSS) as it goes; then `shutdown`. Prints a line a minute and a verdict:
RSS growth over the second half (must stay under 5 MB: a daemon that grows dies in days),
the states seen, overruns, the log complete. Exit 1 on a failed verdict.

    python scripts/soak.py [--seconds S] [--config CONFIG] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAX_GROWTH_KB = 5 * 1024


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def soak(seconds: float, config: str | None, log_dir: Path) -> dict:
    from hil.commands.ctl import CtlClient

    sock = log_dir / "ctl.sock"
    cmd = [sys.executable, "-m", "hil", "sim", *([config] if config else []), "--wall-clock"]
    cmd += ["--arm", "--ctl-socket", str(sock), "--duration", str(seconds + 120)]
    cmd += ["--json", "-q", "--log-dir", str(log_dir)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    while not sock.exists():
        if proc.poll() is not None:
            raise SystemExit(f"the daemon ended at start: {proc.returncode}")
        time.sleep(0.1)
    samples: list[tuple[float, int]] = []
    states: set[str] = set()
    t0 = time.monotonic()
    last_change = last_line = -1
    with CtlClient(sock, timeout_s=10.0) as c:
        while (t := time.monotonic() - t0) < seconds:
            st = c.request({"cmd": "status"})
            states.add(st["state"])
            samples.append((t, rss_kb(proc.pid)))
            if int(t) // 30 != last_change:
                last_change = int(t) // 30
                c.request({"cmd": "setpoint", "value": 30.0 + 20.0 * (last_change % 3)})
            if int(t) // 60 != last_line:
                last_line = int(t) // 60
                print(
                    f"soak {t:5.0f} s: {st['state']}, RSS {samples[-1][1] / 1024:.1f} MB",
                    flush=True,
                )
            time.sleep(1.0)
        c.request({"cmd": "shutdown"})
    out, _ = proc.communicate(timeout=300)
    summary = json.loads(out)
    half = [kb for t, kb in samples if t >= seconds / 2]
    growth = (half[-1] - half[0]) if len(half) > 1 else 0
    ok = growth < MAX_GROWTH_KB and summary["log_complete"] and proc.returncode == 0
    return {
        "ok": bool(ok),
        "seconds": seconds,
        "rss_start_kb": samples[0][1] if samples else None,
        "rss_end_kb": samples[-1][1] if samples else None,
        "rss_growth_second_half_kb": growth,
        "states": sorted(states),
        "cycles": summary["cycles"],
        "overruns": summary["overruns"],
        "skipped_cycles": summary["skipped_cycles"],
        "log": summary["log"],
        "log_complete": summary["log_complete"],
        "exit_status": proc.returncode,
    }


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--config")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="hil-soak-") as tmp:
        r = soak(args.seconds, args.config, Path(tmp))
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        for k, v in r.items():
            print(f"{k:28} {v}")
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
