"""A fast start (issue 12): ``hil sim --no-log`` of a PID^k config imports only what the run
needs. scipy (0.2-0.35 s: the plant's flow matrices are checked without it), the MCAP
library and zstandard (no log is written), cantools (the DBC layout is cached) and
matplotlib must stay out of ``sys.modules``; numpy, python-can and the loop must be in it
(the check itself would pass vacuously otherwise)."""

from __future__ import annotations

import json
import subprocess
import sys

RUN = """
import contextlib, io, json, sys
from hil.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    code = main(["sim", "ma_hori_stable", "--duration", "0.01", "--no-log"])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""

KEPT_OUT = ("scipy", "mcap", "zstandard", "cantools", "matplotlib")
NEEDED = ("numpy", "can", "hil.daemon.loop", "plant_emulator.integrate")


def test_hil_sim_without_a_log_imports_only_what_it_needs() -> None:
    out = subprocess.run(
        [sys.executable, "-c", RUN], capture_output=True, text=True, check=True, timeout=120
    ).stdout
    result = json.loads(out.strip().splitlines()[-1])
    assert result["code"] == 0
    modules = set(result["modules"])
    for name in NEEDED:
        assert name in modules, name
    loaded = sorted(m for m in modules if m.split(".")[0] in KEPT_OUT)
    assert not loaded, loaded
