"""A disk nearly full stops the daemon before the log is lost (a FAULT, mode 0, exit 1).

A real file system of a known size: a 40 MB tmpfs mounted for the test (needs root; skipped,
saying so, otherwise), filled until 10 MB are free, below the writer's warning level of
16 MB but above what a 5 s run needs at start (the start check passes). `hil sim` must see
it within its once-a-second check, FAULT with the cause, and leave a complete log.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.mcapio import is_complete, read_records
from hil.mcapio.topics import EVENTS
from hil.mcapio.writer_proc import LOW_SPACE_BYTES

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=40m", "tmpfs", str(mnt)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_nearly_full_disk_faults_the_run_with_its_log_complete(small_disk):
    free_target = 10 << 20
    assert free_target < LOW_SPACE_BYTES
    filler = small_disk / "filler"
    with open(filler, "wb") as f:
        f.write(b"\0" * (shutil.disk_usage(small_disk).free - free_target))
    logs = small_disk / "logs"
    cmd = [sys.executable, "-m", "hil", "sim", "--duration", "5", "--json", "-q"]
    r = subprocess.run(
        [*cmd, "--log-dir", str(logs)], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 1, r.stderr
    s = json.loads(r.stdout)
    assert s["state"] == "fault" and "nearly full" in s["reason"], s
    assert s["cycles"] <= 1000 + 1  # found at the first once-a-second check
    assert s["log_complete"] and is_complete(Path(s["log"]))
    # the writer's own once-a-second check (one fstatvfs) warns in the log, apart from the FAULT
    messages = [e["message"] for e in read_records(Path(s["log"]), EVENTS)]
    assert sum("log disk nearly full" in m for m in messages) == 1, messages
