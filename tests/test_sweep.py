"""`hil sweep`: the SPEC, the points, the rows against direct runs, the pool and Dask."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from hil.cli import main
from hil.schema import ConfigError
from hil.sweep import RunOptions, base_mapping, parse_spec, run_points
from hil.sweep.evaluate import with_overrides

SHORT = 0.3  # s: enough for the first step's rise, cheap


def _spec(**over) -> dict:
    data = {
        "base": "ma_hori_stable",
        "duration_s": SHORT,
        "parameters": {"controller.kp": [0.3, 0.5, 0.7], "controller.k": [0.5, 0.8]},
    }
    data.update(over)
    return data


def test_grid_is_every_combination_in_order() -> None:
    pts = parse_spec(_spec()).points()
    want = [{"controller.kp": a, "controller.k": b} for a in (0.3, 0.5, 0.7) for b in (0.5, 0.8)]
    assert pts == want


def test_range_and_log_range() -> None:
    spec = parse_spec(
        _spec(parameters={"controller.ki": {"from": 10, "to": 1000, "num": 3, "scale": "log"}})
    )
    np.testing.assert_allclose([p["controller.ki"] for p in spec.points()], [10, 100, 1000])


def test_random_is_seeded_and_within_range() -> None:
    raw = _spec(
        mode="random",
        samples=50,
        seed=7,
        parameters={"controller.kp": {"from": 0.2, "to": 0.9}, "controller.k": [0.5, 1.0]},
    )
    a, b = parse_spec(raw).points(), parse_spec(raw).points()
    assert a == b and len(a) == 50
    assert all(0.2 <= p["controller.kp"] <= 0.9 for p in a)
    assert {p["controller.k"] for p in a} == {0.5, 1.0}
    assert parse_spec({**raw, "seed": 8}).points() != a


@pytest.mark.parametrize(
    ("over", "key"),
    [
        ({"mode": "grd"}, "spec.mode"),
        ({"parameters": {}}, "spec.parameters"),
        ({"parameters": {"controller.kp": {"from": 0, "to": 1}}}, "spec.parameters.controller.kp"),
        ({"mode": "random", "samples": 0}, "spec.samples"),
        ({"metrics": ["overshot"]}, "spec.metrics"),
        ({"duration_s": -1}, "spec.duration_s"),
        ({"bogus": 1}, "spec.bogus"),
    ],
)
def test_bad_spec_names_the_key(over, key) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_spec(_spec(**over))
    assert exc.value.key_path == key


def test_bad_spec_and_unknown_path_exit_2_before_any_run(tmp_path, capsys) -> None:
    p = tmp_path / "s.yaml"
    p.write_text("base: ma_hori_stable\nparameters:\n  controller.kpp: [1.0]\n")
    assert main(["sweep", str(p)]) == 2
    err = capsys.readouterr().err
    assert "spec.parameters.controller.kpp" in err and "keys: type, kp" in err


def _direct_overshoot(over: dict) -> float:
    """The first step's overshoot (true speed), computed here from a direct `run_sim` trace."""
    from hil.config import parse_config
    from hil.daemon.inprocess_rig import run_sim

    _, base = base_mapping("ma_hori_stable")
    cfg = parse_config({**with_overrides(base, over), "duration_s": SHORT})
    sim = run_sim(cfg)
    t = np.frombuffer(sim.result.t_s, dtype=float)
    y = np.frombuffer(sim.true_speed, dtype=float)[: t.size]
    n = max(1, round(0.05 * y.size))
    y_final = y[-n:].mean()
    return max(0.0, (y.max() - y_final) / (y_final - y[0]) * 100.0)


def test_rows_match_direct_runs_and_bad_points_are_rows() -> None:
    _, base = base_mapping("ma_hori_stable")
    points = [{"controller.kp": 0.4}, {"controller.kp": "x"}, {"controller.kp": 0.6}]
    opts = RunOptions(SHORT, ("overshoot_pct", "iae"))
    rows = run_points(base, points, opts, workers=1)
    assert [r["index"] for r in rows] == [0, 1, 2]
    assert rows[1]["state"] == "config_error" and "controller.kp" in rows[1]["error"]
    for r in (rows[0], rows[2]):
        assert r["error"] is None and r["state"] == "finished"
        assert r["overshoot_pct"] == pytest.approx(_direct_overshoot(r["params"]), rel=1e-9)
    assert rows[0]["overshoot_pct"] != rows[2]["overshoot_pct"]  # the override took effect


def test_pool_and_dask_give_the_serial_rows() -> None:
    distributed = pytest.importorskip("distributed")
    _, base = base_mapping("ma_hori_stable")
    points = [{"controller.kp": kp} for kp in (0.35, 0.5, 0.65)]
    opts = RunOptions(0.15, ("overshoot_pct", "iae", "saturation_share"))
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    serial = strip(run_points(base, points, opts, workers=1))
    seen = []
    pooled = strip(
        run_points(
            base, points, opts, workers=2, chunk=1, on_progress=lambda d, n: seen.append((d, n))
        )
    )
    assert pooled == serial
    assert seen[-1] == (3, 3) and len(seen) == 3
    with (
        distributed.LocalCluster(
            n_workers=1,
            threads_per_worker=2,
            processes=False,
            protocol="tcp://",
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        assert strip(run_points(base, points, opts, scheduler=client, chunk=2)) == serial
        assert strip(run_points(base, points, opts, scheduler=cluster.scheduler_address)) == serial


def test_cli_table_json_csv_figure(tmp_path, capsys) -> None:
    pytest.importorskip("matplotlib")
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "base: ma_hori_stable\nduration_s: 0.15\nmetrics: [overshoot_pct, iae]\n"
        "parameters:\n  controller.kp: [0.4, 0.6]\n"
    )
    out_csv, out_png = tmp_path / "o.csv", tmp_path / "o.png"
    rc = main(
        [
            "sweep",
            str(spec),
            "--workers",
            "1",
            "--json",
            "--csv",
            str(out_csv),
            "--figure",
            str(out_png),
        ]
    )
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    with out_csv.open() as f:
        back = list(csv.DictReader(f))
    assert [float(r["controller.kp"]) for r in back] == [0.4, 0.6]
    assert [float(r["iae"]) for r in back] == pytest.approx([r["iae"] for r in rows], rel=1e-12)
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["sweep", str(spec), "--workers", "1", "-q"]) == 0
    assert "controller.kp" in capsys.readouterr().out.splitlines()[0]
