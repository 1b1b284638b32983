"""`hil design` end to end: JSON keys, the papers' numbers, status 2 on infeasible input."""

from __future__ import annotations

import json
import re
import subprocess
import sys


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", "design", *args], capture_output=True, text=True, timeout=60
    )


DULF = [
    "--plant-gain",
    "194",
    "--plant-tau",
    "0.06025",
    "--wgc",
    "3",
    "--alpha",
    "0.95",
    "--k",
    "0.95",
]


def test_fopi_json_with_the_paper_approximant() -> None:
    r = _hil("fopi", *DULF, "--approx", "crone1", "--order", "2", "--band", "0.3", "30", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ("kp", "ki", "alpha", "phase_margin_deg", "gain_crossover_rad_s", "approx"):
        assert key in d
    for key in ("num", "den", "phase_margin_deg", "gain_crossover_rad_s", "dc_gain"):
        assert key in d["approx"]
    assert abs(d["kp"] - 0.0016004) < 5e-8 and abs(d["ki"] - 0.044671) < 5e-7
    # descending powers of s, the paper's printed digits
    assert [round(x, 4) for x in d["approx"]["num"]] == [0.0034, 0.0627, 0.1488]
    assert [round(x, 4) for x in d["approx"]["den"]] == [1.0, 3.4955, 1.0098]


def test_fopi_text_output_and_default_band() -> None:
    r = _hil("fopi", *DULF, "--approx", "oustaloup", "--order", "1")
    assert r.returncode == 0, r.stderr
    kp = float(re.search(r"Kp = (\S+)", r.stdout).group(1))
    assert abs(kp - 0.0016004) < 5e-8 and "phase margin" in r.stdout
    assert "band 0.3..30" in r.stdout  # [w/10, 10 w] by default


def test_kessler_and_cdm_json() -> None:
    k = json.loads(
        _hil("kessler", "--plant-gain", "194", "--plant-tau", "0.06025", "--json").stdout
    )
    assert abs(k["ti"] - 23.377) < 5e-4 and 65 < k["phase_margin_deg"] < 66
    c = _hil(
        "cdm", "--jm", "0.0007", "--jg", "0.0034", "--jl", "0.0029", "--ks", "198.49", "--json"
    )
    d = json.loads(c.stdout)
    assert abs(d["kp"] - 0.9754) < 5e-5 and abs(d["ki"] - 72.178) < 5e-4
    assert abs(d["kd"] + 0.00278) < 5e-6


def test_infeasible_requests_exit_2_with_the_feasible_range() -> None:
    r = _hil(
        "fopi",
        "--plant-gain",
        "194",
        "--plant-tau",
        "0.06025",
        "--wgc",
        "3",
        "--alpha",
        "0.5",
        "--k",
        "0.95",
    )
    assert r.returncode == 2 and "feasible range" in r.stderr and "Traceback" not in r.stderr
    r = _hil("fopi", *DULF[:-2], "--k", "1.0")
    assert r.returncode == 2 and "0 < k < 1" in r.stderr
    r = _hil("kessler", "--plant-gain", "194", "--plant-tau", "-0.1")
    assert r.returncode == 2 and "time constant must be > 0" in r.stderr


def test_approx_table_lists_every_realisation() -> None:
    r = _hil("approx", "--exponent", "-0.95", "--memory", "2000", "--json")
    assert r.returncode == 0, r.stderr
    rows = {d["realisation"]: d for d in json.loads(r.stdout)}
    assert len(rows) == 8
    # the paper's approximant over its own band: DC gain of s^-0.95's CRONE form
    assert abs(rows["crone1 n=2 continuous"]["dc_gain"] - 3.26205) < 1e-5
    gl, cc = rows["gl L/T=2000"], rows["constant_cost L/T=2000"]
    assert abs(gl["max_mag_db"] - cc["max_mag_db"]) < 1e-3
    r = _hil("approx", "--exponent", "-0.95", "--band", "1", "4000")
    assert r.returncode == 2 and "Nyquist" in r.stderr
