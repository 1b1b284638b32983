"""`hil replay --controller CONFIG` (what-if): the logged setpoints against another controller.

The metrics printed for the logged run must equal what `hil sim --json` printed for it, and
the what-if run's must equal a `hil sim` of the other config given the same setpoint
profile and length: two independent runs of the daemon's path, compared key by key.
"""

from __future__ import annotations

import json

import pytest

from hil.mcapio import LogReader, schemas
from hil.mcapio.topics import CONFIG, CYCLE
from tests.test_replay_check import CONFIGS, hil, sim_log, write_config

STEPS = [[0.0, 30.0], [0.4, 60.0]]


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 0.8 s `hil sim` of the stable config with its own two steps, and its summary."""
    tmp = tmp_path_factory.mktemp("whatif")

    def edit(d: dict) -> None:
        d["setpoint"]["steps"] = STEPS
        d["duration_s"] = 0.8

    cfg = write_config(tmp, "ma_hori_stable", "logged_run", edit)
    return tmp, cfg


def _summary(capsys, tmp, cfg_path):
    return sim_log(capsys, tmp, cfg_path)


def test_whatif_metrics_equal_both_hil_sim_runs(capsys, logged, tmp_path):
    tmp, cfg_path = logged
    log, sim = _summary(capsys, tmp_path, cfg_path)
    other = CONFIGS / "ma_hori_paper.yaml"
    rc, out, err = hil(
        capsys, "replay", str(log), "--controller", str(other), "--json", "--log-dir", str(tmp_path)
    )
    assert rc == 0, err
    d = json.loads(out)
    # the logged run: what hil sim printed for it
    assert d["logged"]["steps"] == sim["steps"]
    assert d["logged"]["steps_true_speed"] == sim["steps_true_speed"]

    # the what-if run: a hil sim of the other config with the logged setpoints and length
    def edit(c: dict) -> None:
        c["setpoint"]["steps"] = STEPS
        c["duration_s"] = 0.8

    same = write_config(tmp_path, "ma_hori_paper", "ma_hori_paper", edit)
    _, direct = sim_log(capsys, tmp_path / "direct", same)
    assert d["whatif"]["steps"] == direct["steps"]
    assert d["whatif"]["steps_true_speed"] == direct["steps_true_speed"]
    assert [m["setpoint"] for m in d["whatif"]["steps"]] == [30.0, 60.0]
    assert d["whatif"]["steps"] != d["logged"]["steps"]  # another controller, other figures
    # the new MCAP: written where asked, complete, with the what-if config as revision 0
    new = LogReader(d["whatif_log"])
    assert new.complete and d["whatif_log"].startswith(str(tmp_path))
    rev0 = next(new.records(CONFIG))
    assert rev0["config"]["controller"]["kp"] == 18.032
    assert schemas.config_from_log(rev0["config"])["setpoint"]["steps"] == STEPS
    assert sum(1 for _ in new.records(CYCLE)) == sim["cycles"]


def test_whatif_prints_the_table_side_by_side(capsys, logged, tmp_path):
    tmp, cfg_path = logged
    log, _ = _summary(capsys, tmp_path, cfg_path)
    other = CONFIGS / "ma_hori_paper.yaml"
    rc, out, err = hil(
        capsys, "replay", str(log), "--controller", str(other), "--log-dir", str(tmp_path)
    )
    assert rc == 0, err
    assert "logged logged_run" in out and "what-if ma_hori_paper" in out
    assert out.count("overshoot %") == 4  # two steps, measured and true speed
    assert "what-if log " + str(tmp_path) in out


def test_whatif_window_summarises_the_same_cycles_of_both_runs(capsys, logged, tmp_path):
    tmp, cfg_path = logged
    log, _ = _summary(capsys, tmp_path, cfg_path)
    other = CONFIGS / "ma_hori_paper.yaml"
    rc, out, err = hil(
        capsys,
        "replay",
        str(log),
        "--controller",
        str(other),
        "--json",
        "--log-dir",
        str(tmp_path),
        "--start",
        "0.4",
    )
    assert rc == 0, err
    d = json.loads(out)
    # the first step is outside the window: only the step at 0.4 s is summarised
    assert [m["t0_s"] for m in d["logged"]["steps"]] == [0.4]
    assert [m["t0_s"] for m in d["whatif"]["steps"]] == [0.4]


def test_whatif_with_a_bad_config_exits_2(capsys, logged, tmp_path):
    tmp, cfg_path = logged
    log, _ = _summary(capsys, tmp_path, cfg_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("timing: {perod_s: 0.001}\n")
    rc, _, err = hil(capsys, "replay", str(log), "--controller", str(bad))
    assert rc == 2 and "perod_s" in err

    def slow(c: dict) -> None:
        c["limits"]["speed_max_rad_s"] = 40.0  # the logged 60 rad/s step is beyond it

    tight = write_config(tmp_path, "ma_hori_paper", "tight", slow)
    rc, _, err = hil(capsys, "replay", str(log), "--controller", str(tight))
    assert rc == 2 and "speed_max_rad_s" in err


def test_the_whatif_note_names_the_rig_keys_that_differ() -> None:
    import dataclasses

    from hil.commands.replay import _whatif_notes
    from hil.config import load_config

    a = load_config("configs/ma_hori_stable.yaml")
    drive = dataclasses.replace(a.rig.drive, limit=a.rig.drive.limit * 2)
    b = dataclasses.replace(a, rig=dataclasses.replace(a.rig, drive=drive))
    assert _whatif_notes(a, a) == []
    (note,) = _whatif_notes(a, b)
    assert "in rig.drive.limit:" in note and "more" not in note
