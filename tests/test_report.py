"""`hil report`: its figures read back against the log, and its step metrics against `hil sim`.

The logs are real: a lockstep `hil sim` run (plant state in the file) and a `hil sim
--wall-clock` run (real wake lateness). Every expectation is computed here from the log's
records through LogReader, independently of hil.report.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.mcapio.reader import LogReader
from tests.stall_tolerant import stall_tolerant, write_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "ma_hori_stable.yaml"


def _hil(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=300
    )
    if check:
        assert r.returncode == 0, r.stderr
    return r


def _sim(tmp: Path, *extra: str, config: Path = CONFIG) -> tuple[Path, dict]:
    r = _hil("sim", str(config), "--log-dir", str(tmp), "--json", *extra)
    s = json.loads(r.stdout)
    return Path(s["log"]), s


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory) -> tuple[Path, dict]:
    return _sim(tmp_path_factory.mktemp("lockstep"), "--duration", "2.5")


@pytest.fixture(scope="module")
def wall(tmp_path_factory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("wall")
    # the shipped limits FAULT a wall-clock run on a loaded machine (exit 1, seen at load 10)
    config = write_config(stall_tolerant(CONFIG), tmp / "wall.yaml")
    return _sim(tmp, "--duration", "1.0", "--wall-clock", config=config)


# --- metrics: the report's --json against hil sim's --json, two real processes ---------------


def test_json_step_metrics_equal_what_hil_sim_printed(lockstep, tmp_path: Path) -> None:
    log, sim = lockstep
    r = _hil("report", str(log), "--out", str(tmp_path / "out"), "--json")
    doc = json.loads(r.stdout)
    (run,) = doc["runs"]
    assert len(sim["steps"]) == 3
    assert run["steps"] == sim["steps"]
    assert run["steps_true_speed"] == sim["steps_true_speed"]
    assert sorted(Path(p).name for p in doc["figures"]) == [
        "command.png",
        "error.png",
        "speed.png",
        "timing.png",
    ]
    assert Path(doc["html"]).is_file()


def test_text_table_has_a_row_per_step_and_speed(lockstep, tmp_path: Path) -> None:
    log, sim = lockstep
    r = _hil("report", str(log), "--out", str(tmp_path))
    rows = [ln for ln in r.stdout.splitlines() if log.stem in ln and "wrote" not in ln]
    assert len(rows) == len(sim["steps"]) + len(sim["steps_true_speed"])
    for m, line in zip(sim["steps"], rows, strict=False):
        assert f"{m['overshoot_pct']:.2f}" in line


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["/nonexistent/x.mcap"], "/nonexistent/x.mcap"),
        (["LOG", "--start", "soon"], "--start"),
        (["LOG", "--topics", "/nope"], "/nope"),
        (["LOG", "--start", "1000"], "no /hil/cycle records"),
    ],
)
def test_bad_input_exits_2_naming_it(lockstep, tmp_path: Path, args, named) -> None:
    log, _ = lockstep
    argv = [str(log) if a == "LOG" else a for a in args]
    r = _hil("report", *argv, "--out", str(tmp_path / "o"), check=False)
    assert r.returncode == 2, r.stderr
    assert named in r.stderr and "Traceback" not in r.stderr


# --- figures read back ------------------------------------------------------------------------


def _field(rec: dict, key: str) -> float:
    v = rec.get(key)
    if isinstance(v, bool):
        return float(v)
    return float(v) if isinstance(v, int | float) else math.nan


class Expected:
    """What each plotted field of one log should span, from LogReader records alone."""

    def __init__(self, path: Path) -> None:
        reader = LogReader(path)
        self.cycles = list(reader.records("/hil/cycle"))
        self.label = path.name.removesuffix(".mcap")
        plant = reader.by_seq("/plant/state")
        (config,) = list(reader.records("/hil/config"))
        limits = config["config"]["limits"]
        self.values: dict[str, np.ndarray] = {
            k: np.array([_field(r, k) for r in self.cycles])
            for k in (
                "plant_time_s",
                "speed_rad_s",
                "setpoint_rad_s",
                "error_rad_s",
                "command_raw",
                "command_applied",
                "lateness_us",
            )
        }
        n = len(self.cycles)
        top = float(limits["output_max"])
        bottom = -top if limits.get("output_min") is None else float(limits["output_min"])
        self.values["limits.output_max"] = np.full(n, top)
        self.values["limits.output_min"] = np.full(n, bottom)
        if plant:
            wrap = 1 << 16  # short runs: no wrap; the merge is tested in test_unwrap
            self.values["plant.motor_speed_rad_s"] = np.array(
                [
                    plant.get(r["seq"] % wrap, {}).get("motor_speed_rad_s", math.nan)
                    for r in self.cycles
                ]
            )
        t0_ns = next(iter(reader.messages())).log_time_ns
        first_cycle_ns = next(iter(reader.messages(["/hil/cycle"]))).log_time_ns
        t_first = self.values["plant_time_s"][0]
        self.state_times = {
            round(t_first + (m.log_time_ns - first_cycle_ns) * 1e-9, 6)
            for m in reader.messages(["/hil/events"])
            if m.record()["message"].startswith("state ")
        }
        self.t0_ns = t0_ns
        self.saturated = any(r.get("saturated") for r in self.cycles)


@pytest.fixture(scope="module")
def figures(lockstep, wall):
    from hil.report.data import load_run
    from hil.report.figures import build_figures

    paths = [lockstep[0], wall[0]]
    runs = [load_run(p) for p in paths]
    return {f.name: f for f in build_figures(runs)}, [Expected(p) for p in paths]


def _lines(ax) -> dict[str, object]:
    return {ln.get_gid(): ln for ln in ax.get_lines() if ln.get_gid() and "|" in ln.get_gid()}


def _check_lines(ax, expected: list[Expected], fields: list[str]) -> None:
    lines = _lines(ax)
    want = {f"{e.label}|{f}" for e in expected for f in fields if f in e.values}
    assert set(lines) == want  # line count and which field each draws
    for e in expected:
        t = e.values["plant_time_s"]
        for f in fields:
            if f not in e.values:
                continue
            line = lines[f"{e.label}|{f}"]
            x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
            v = e.values[f]
            if line.get_drawstyle() == "steps-post":  # drawn at its changes: the same steps
                held = y[np.searchsorted(x, t, side="right") - 1]
                assert np.array_equal(held, v, equal_nan=True), f
            else:
                assert x.size == len(e.cycles)  # short runs: every sample drawn
            assert (x.min(), x.max()) == (t.min(), t.max())
            assert (np.nanmin(y), np.nanmax(y)) == (np.nanmin(v), np.nanmax(v)), f
            assert e.label in line.get_label()


def _check_axes_text(ax, *units: str) -> None:
    assert ax.get_title()
    for label, unit in zip((ax.get_xlabel(), ax.get_ylabel()), units, strict=True):
        assert f"({unit}" in label, label


def _legend_names(ax) -> set[str]:
    return {t.get_text() for t in ax.get_legend().get_texts()}


def test_speed_figure(figures) -> None:
    figs, expected = figures
    (ax,) = figs["speed"].figure.axes
    _check_axes_text(ax, "s", "rad/s")
    fields = ["setpoint_rad_s", "speed_rad_s", "plant.motor_speed_rad_s"]
    _check_lines(ax, expected, fields)
    assert "plant.motor_speed_rad_s" in expected[0].values  # the lockstep log has the plant
    for e in expected:
        assert any(e.label in name for name in _legend_names(ax))


def test_command_figure_with_limits_and_saturation(figures) -> None:
    figs, expected = figures
    (ax,) = figs["command"].figure.axes
    _check_axes_text(ax, "s", "Nm")
    fields = ["command_raw", "command_applied", "limits.output_max", "limits.output_min"]
    _check_lines(ax, expected, fields)
    shaded = [c for c in ax.collections if c.get_label().endswith(": saturated")]
    assert len(shaded) == sum(e.saturated for e in expected)
    assert expected[0].saturated  # the ma_hori_stable steps saturate


def test_error_figure(figures) -> None:
    figs, expected = figures
    (ax,) = figs["error"].figure.axes
    _check_axes_text(ax, "s", "rad/s")
    _check_lines(ax, expected, ["error_rad_s"])


def test_timing_figure_histogram_and_over_time(figures) -> None:
    figs, expected = figures
    hist, over = figs["timing"].figure.axes
    assert hist.get_title() and "(µs)" in hist.get_xlabel() and hist.get_ylabel() == "cycles"
    _check_axes_text(over, "s", "µs")
    _check_lines(over, expected, ["lateness_us"])
    stairs = {p.get_gid(): p for p in hist.patches if p.get_gid()}
    assert set(stairs) == {f"{e.label}|lateness_us" for e in expected}
    for e in expected:
        values, edges, _ = stairs[f"{e.label}|lateness_us"].get_data()
        late = e.values["lateness_us"]
        late = late[np.isfinite(late)]
        assert values.sum() == late.size
        if late.max() > late.min():
            assert (edges[0], edges[-1]) == (late.min(), late.max())
    wall = expected[1].values["lateness_us"]
    assert np.nanmax(wall) > 0  # the wall-clock log really has lateness to show


def test_state_changes_are_marked(figures) -> None:
    figs, expected = figures
    (ax,) = figs["speed"].figure.axes
    for i, e in enumerate(expected):
        colour = f"C{i}"
        marked = {
            round(float(ln.get_xdata()[0]), 6)
            for ln in ax.get_lines()
            if ln.get_linestyle() == ":" and not ln.get_gid() and ln.get_color() == colour
        }
        assert e.state_times and marked == e.state_times


def test_saved_pngs_are_the_figures(figures, tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    figs, _ = figures
    for f in figs.values():
        path = tmp_path / f"{f.name}.png"
        path.write_bytes(f.png())
        img = mpimg.imread(path)
        assert img.shape[:2] == (420, 1100)
        assert img[..., :3].std() > 0.01  # not a blank canvas


def test_plant_seq_unwrap_merges_across_2_16() -> None:
    from hil.report.data import merge_by_seq, unwrap_seq

    cycle_seq = np.arange(65000, 70000, dtype=np.int64)
    plant_seq = cycle_seq % (1 << 16)
    values = cycle_seq.astype(float) * 0.5
    merged = merge_by_seq(cycle_seq, unwrap_seq(plant_seq, cycle_seq), values)
    assert np.array_equal(merged, values)
    gaps = merge_by_seq(cycle_seq, cycle_seq[::2], values[::2])
    assert np.array_equal(gaps[::2], values[::2]) and np.isnan(gaps[1::2]).all()


def test_envelope_keeps_every_bucket_extreme_and_only_samples() -> None:
    from hil.report.figures import ENVELOPE_BUCKETS, envelope

    rng = np.random.default_rng(7)
    n = 600_001  # a 10-minute 1 kHz run, not a multiple of the bucket count
    y = np.cumsum(rng.normal(size=n))
    y[12_345] = np.nan
    idx = envelope(y)
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == n - 1
    assert idx.size < 5 * ENVELOPE_BUCKETS  # decimated
    width = n // ENVELOPE_BUCKETS
    kept = set(idx.tolist())
    for start in range(0, n, width):  # each bucket's own min and max, found by hand
        chunk = y[start : start + width]
        finite = np.flatnonzero(np.isfinite(chunk))
        best_lo = start + finite[np.argmin(chunk[finite])]
        best_hi = start + finite[np.argmax(chunk[finite])]
        assert best_lo in kept and best_hi in kept
    assert 12_345 in kept  # the gap stays a gap
    short = np.arange(10.0)
    assert np.array_equal(envelope(short), np.arange(10))


def test_saturation_shading_covers_the_logged_saturated_runs(figures) -> None:
    figs, expected = figures
    (ax,) = figs["command"].figure.axes
    for e in expected:
        spans, start = [], None
        t = e.values["plant_time_s"]
        for i, r in enumerate(e.cycles):
            if r.get("saturated") and start is None:
                start = i
            if not r.get("saturated") and start is not None:
                spans.append((t[start], t[i]))
                start = None
        if start is not None:
            spans.append((t[start], t[-1]))
        shaded = [c for c in ax.collections if c.get_gid() == f"{e.label}|saturated"]
        if not spans:
            assert shaded == []
            continue
        (coll,) = shaded
        boxes = [(p.vertices[:, 0].min(), p.vertices[:, 0].max()) for p in coll.get_paths()]
        assert boxes == spans


def _split(log: Path, tmp: Path, state_name: str) -> tuple[Path, Path]:
    """The log without /plant/state, and a separate state log (as `hil emulate` writes)."""
    from hil import mcapio
    from hil.config import LoggingConfig

    cfg = LoggingConfig(queue_size=65536, flush_interval_s=0.1)
    main, state = tmp / "run.mcap", tmp / state_name
    with (
        mcapio.open_sink(main, cfg, writer="inline") as a,
        mcapio.open_sink(state, cfg, writer="inline") as b,
    ):
        for m in LogReader(log).messages():
            (b if m.topic == "/plant/state" else a).put(m.topic, m.record(), m.log_time_ns)
    return main, state


@pytest.mark.parametrize("how", ["--plant", "beside"])
def test_true_speed_from_a_separate_state_log(lockstep, tmp_path: Path, how) -> None:
    log, sim = lockstep
    name = "emulator.mcap" if how == "--plant" else "run.plant.mcap"
    main, state = _split(log, tmp_path, name)
    extra = ["--plant", str(state)] if how == "--plant" else []
    alone = json.loads(_hil("report", str(main), "--out", str(tmp_path / "o"), "--json").stdout)
    if how == "--plant":
        assert "steps_true_speed" not in alone["runs"][0]  # not in the file, not beside it
    r = _hil("report", str(main), *extra, "--out", str(tmp_path / "o"), "--json")
    (run,) = json.loads(r.stdout)["runs"]
    assert run["steps"] == sim["steps"]
    assert run["steps_true_speed"] == sim["steps_true_speed"]


def test_window_selects_the_cycles_by_time_and_by_seq(lockstep, tmp_path: Path) -> None:
    log, _ = lockstep
    cycles = list(LogReader(log).messages(["/hil/cycle"]))
    t0 = next(iter(LogReader(log).messages())).log_time_ns
    lo, hi = t0 + 1_000_000_000, t0 + 1_500_000_000
    inside = [m for m in cycles if lo <= m.log_time_ns <= hi]
    r = _hil("report", str(log), "--start", "1.0", "--end", "1.5", "--out", str(tmp_path), "--json")
    (run,) = json.loads(r.stdout)["runs"]
    assert run["cycles"] == len(inside) > 0
    assert [m["t0_s"] for m in run["steps"]] == [1.0]  # the step at 1 s only
    r = _hil("report", str(log), "--start", "seq:100", "--end", "seq:199", "--out", str(tmp_path),
             "--json")  # fmt: skip
    assert json.loads(r.stdout)["runs"][0]["cycles"] == 100
