"""A sweep point imports only what it runs: scipy (0.5 s to import, for the model's margins)
only when a margin metric is asked for, and the fork server that the pool's workers fork
from has imported everything a point runs, so a worker imports nothing more at its first
point. Each check in a fresh interpreter (this one has imported everything already)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

_POINT = """
import json, sys
import hil.sweep.runner as runner
import importlib
preload = sys.argv[2] == "preload"
if preload:
    for name in runner.PRELOAD:
        importlib.import_module(name)
before = set(sys.modules)
from hil.sweep import base_mapping
from hil.sweep.evaluate import evaluate_point
_, base = base_mapping("ma_hori_stable")
metrics = tuple(sys.argv[1].split(","))
row = evaluate_point(base, 0, {}, duration_s=0.05, metrics=metrics)
new = sorted(m for m in set(sys.modules) - before if m.split(".")[0] in ("hil", "drivers", "plant_emulator", "scipy"))
print(json.dumps({"error": row["error"], "scipy": "scipy" in sys.modules, "new": new}))
"""


def _point(metrics: str, preload: bool) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _POINT, metrics, "preload" if preload else "cold"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_point_without_margin_metrics_never_imports_scipy() -> None:
    got = _point("overshoot_pct,iae", preload=False)
    assert got["error"] is None and got["scipy"] is False


@pytest.mark.parametrize("metrics", ["overshoot_pct,iae", "phase_margin_deg"])
def test_after_the_preload_a_point_imports_no_module_of_the_project(metrics) -> None:
    got = _point(metrics, preload=True)
    assert got["error"] is None
    project = [m for m in got["new"] if not m.startswith("scipy") and m != "hil.sweep.margins"]
    assert project == []
    assert got["scipy"] is (metrics == "phase_margin_deg")  # asked for: then imported
