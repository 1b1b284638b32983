"""`hil commission`: a right rig passes; a misconfigured emulator fails the right check.

The misconfiguration is the config the emulator plays (``--sim-rig``), the daemon keeping
the shipped one: a reversed encoder fails only the sign check, half the counts/rev only the
counts/rev check, a rig without a working command watchdog only the watchdog check.
"""

from __future__ import annotations

import json

import pytest
import yaml

from hil.cli import main
from hil.config import config_to_dict, load_config

CFG = "configs/dulf_dc_motor.yaml"


def _commission(capsys, *argv) -> tuple[int, dict]:
    rc = main(["commission", CFG, "--sim", "--json", "--no-log", "-q", *argv])
    return rc, json.loads(capsys.readouterr().out)


def _rig(tmp_path, section: str, **values) -> str:
    d = config_to_dict(load_config(CFG))
    d[section].update(values)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(d))
    return str(path)


def _results(out: dict) -> dict[str, str]:
    return {c["check"]: c["result"] for c in out["checks"]}


def test_the_shipped_rig_passes(capsys):
    rc, out = _commission(capsys)
    assert rc == 0 and out["passed"]
    assert set(_results(out).values()) == {"pass"}


@pytest.mark.parametrize(
    ("section", "values", "fails"),
    [
        ("encoder", {"sign": -1}, "sign"),
        ("encoder", {"pulses_per_rev": 4000}, "counts/rev"),
        ("rig", {"watchdog_s": 1.0}, "watchdog"),  # the drill lasts 0.6 s: no trip seen in time
    ],
)
def test_a_misconfigured_rig_fails_its_check_only(capsys, tmp_path, section, values, fails):
    rc, out = _commission(capsys, "--sim-rig", _rig(tmp_path, section, **values))
    assert rc == 1 and not out["passed"]
    results = _results(out)
    assert results.pop(fails) == "fail"
    assert set(results.values()) == {"pass"}


def test_a_real_rig_needs_arm(capsys):
    assert main(["commission", CFG, "--no-log"]) == 2
    assert "--arm" in capsys.readouterr().err


def test_a_pulse_beyond_the_limits_is_refused(capsys):
    assert main(["commission", CFG, "--sim", "--pulse", "1.5", "--no-log"]) == 2
    assert "--pulse = 1.5" in capsys.readouterr().err


def test_the_run_is_logged_to_mcap(capsys, tmp_path):
    """The pulses, the drill and the true plant are in the run's MCAP (the normal run log)."""
    from hil.mcapio import CYCLE, PLANT_STATE
    from hil.mcapio.reader import LogReader

    rc = main(["commission", CFG, "--sim", "--json", "-q", "--log-dir", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    reader = LogReader(out["log"])
    cycles = list(reader.records(CYCLE))
    commands = {round(r["command_applied"], 6) for r in cycles if r["state"] == "running"}
    assert {0.2, -0.2, 0.0} <= commands  # both pulses (0.2 x output_max) and the rests
    assert cycles[-1]["state"] == "fault"  # the drill ends in the rig's latched watchdog
    states = list(reader.records(PLANT_STATE))
    assert states[-1]["watchdog_tripped"] is True
