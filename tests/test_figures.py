"""The figures README.md and docs/*.md quote are checked against a run of the thing itself.

Every expected value here is parsed from the documents' own sentences (a regex over the
sentence as written), never typed into this file, and compared with a fresh run to the
precision the text states: a figure written with d decimals must agree to half a unit of
its last digit (``9.6`` covers 9.55..9.65, ``345`` covers 344.5..345.5). So an edit of a
figure and a change of behaviour both fail here. A sentence rewritten so that its pattern no
longer matches fails too ("update the pattern"): rewrite the pattern with the sentence.

Left out on purpose: timings on this machine (us per call, real-time factors, wake-up
lateness): they belong to docs/benchmarks.md and bench/, and vary with the load.

Runs (about 10 s of CPU): the three shipped configs of "What the shipped configs measure"
once each over their duration (module fixtures, shared), the CDM gain on the stable config,
a 5 s ``hil sim`` with its MCAP log, and bench/bench_mcaplog.py's size measurement.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import re
import tempfile
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.config import load_config
from hil.daemon.inprocess_rig import run_sim
from hil.mcapio import CYCLE
from hil.mcapio import sink as sink_mod
from hil.mcapio.sink import NullSink
from hil.metrics import step_summaries

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
NUM = r"(\d+(?:\.\d+)?)"


@cache
def doc(name: str) -> str:
    """A document's text with every run of whitespace (line breaks too) made one space."""
    return " ".join((ROOT / name).read_text(encoding="utf-8").split())


def figures(name: str, pattern: str) -> dict[str, str]:
    """The named groups of ``pattern`` in ``name`` (whitespace-normalised), as written."""
    m = re.search(pattern, doc(name))
    assert m, f"{name}: the sentence this test reads has changed; update the pattern:\n{pattern}"
    return m.groupdict()


def decimals(written: str) -> int:
    return len(written.split(".")[1]) if "." in written else 0


def agrees(measured: float | None, written: str) -> bool:
    """``measured`` rounds to ``written`` at the precision the text states."""
    if measured is None or not math.isfinite(measured):
        return False
    return abs(measured - float(written)) <= 0.5 * 10 ** -decimals(written) + 1e-9


def check(label: str, measured: float | None, written: str) -> None:
    assert agrees(measured, written), f"{label}: the text says {written}, a run gives {measured!r}"


def cli_json(*args: str) -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main([*args])
    assert status in (0, None), (args, out.getvalue())
    return json.loads(out.getvalue())


class CommandSink(NullSink):
    """Keeps the applied command of every /hil/cycle record (no file)."""

    def __init__(self) -> None:
        self.command: list[float] = []

    def put(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        if topic == CYCLE:
            self.command.append(record["command_applied"])
        return True


@dataclasses.dataclass
class Sim:
    cfg: object
    steps: list[dict]  # step_summaries on the true plant speed, as `hil sim --json` has them
    saturation_share: float
    t: np.ndarray
    saturated: np.ndarray
    true_speed: np.ndarray
    result: object
    command: np.ndarray


def simulate(cfg) -> Sim:
    sink = CommandSink()
    sim = run_sim(cfg, sink)  # the config's duration
    r = sim.result
    assert r.state == "finished", (r.state, r.reason)
    return Sim(
        cfg,
        step_summaries(r.t_s, sim.true_speed, r.saturated, cfg.setpoint.steps),
        r.saturation_share,
        np.frombuffer(r.t_s, dtype=np.float64).copy(),
        np.frombuffer(r.saturated, dtype=np.int8).astype(bool),
        np.frombuffer(sim.true_speed, dtype=np.float64).copy(),
        r,
        np.asarray(sink.command, dtype=float),
    )


@pytest.fixture(scope="module")
def stable() -> Sim:
    return simulate(load_config(CONFIGS / "ma_hori_stable.yaml"))


@pytest.fixture(scope="module")
def paper() -> Sim:
    return simulate(load_config(CONFIGS / "ma_hori_paper.yaml"))


@pytest.fixture(scope="module")
def dulf() -> Sim:
    return simulate(load_config(CONFIGS / "dulf_dc_motor.yaml"))


# --- README: what the shipped configs measure -------------------------------------------

STABLE = (
    r"`ma_hori_stable\.yaml` \(Kp retuned to (?P<kp>" + NUM + r"): the CDM Kp = (?P<kp_cdm>"
    r"\d+\.\d+) limit-cycles on the undamped Table 1 rig, the command swinging the full "
    r"±(?P<limit>" + NUM + r") Nm\) overshoots (?P<os_lo>" + NUM + r")-(?P<os_hi>" + NUM + r")"
    r" % and settles to (?P<band>\d+) % in (?P<ts_lo>" + NUM + r")-(?P<ts_hi>" + NUM + r") s, "
    r"with (?P<sat>" + NUM + r") % of cycles saturated during the rises;"
)
PAPER = (
    r"`ma_hori_paper\.yaml` \(Kp = (?P<kp>" + NUM + r")\) is saturated in (?P<sat>" + NUM + r")"
    r" % of cycles and never reaches the setpoint \(a rigid body alone needs "
    r"Kp < 2J/T = (?P<kp_max>" + NUM + r")\);"
)
DULF = (
    r"`dulf_dc_motor\.yaml` reaches (?P<setpoint>" + NUM + r") rad/s without overshoot, "
    r"rise (?P<rise>" + NUM + r") s, (?P<band>\d+) % settling (?P<ts>" + NUM + r") s, "
    r"no saturation\."
)
DEMO = (
    r"`make demo` runs `hil sim` on `configs/(?P<config>[\w.]+)` for (?P<duration>" + NUM + r")"
    r" simulated seconds"
)


def test_readme_ma_hori_stable(stable: Sim) -> None:
    f = figures("README.md", STABLE)
    cfg = stable.cfg
    assert cfg.controller.kp == float(f["kp"]) and cfg.rig.drive.limit == float(f["limit"])
    overshoot = [s["overshoot_pct"] for s in stable.steps]
    check("smallest overshoot of the steps, %", min(overshoot), f["os_lo"])
    check("largest overshoot of the steps, %", max(overshoot), f["os_hi"])
    settling = [s["settling_time_s"][f"{f['band']}%"] for s in stable.steps]
    assert None not in settling, settling
    check("shortest settling time, s", min(settling), f["ts_lo"])
    check("longest settling time, s", max(settling), f["ts_hi"])
    check("saturated cycles, %", 100 * stable.saturation_share, f["sat"])
    # "during the rises": no cycle is saturated after its step has settled into the band
    for s, ts in zip(stable.steps, settling, strict=True):
        late = stable.saturated & (stable.t >= s["t0_s"] + ts)
        nxt = [x["t0_s"] for x in stable.steps if x["t0_s"] > s["t0_s"]]
        if nxt:
            late &= stable.t < min(nxt)
        assert not late.any(), f"saturated after the step at {s['t0_s']} s settled"


def test_readme_cdm_gain_limit_cycles(stable: Sim) -> None:
    """The CDM Kp on the stable config: never settles, the command swings the full limit."""
    f = figures("README.md", STABLE)
    cfg = stable.cfg
    cdm = dataclasses.replace(
        cfg, controller=dataclasses.replace(cfg.controller, kp=float(f["kp_cdm"]))
    )
    run = simulate(cdm)
    assert all(s["settling_time_s"][f"{f['band']}%"] is None for s in run.steps), run.steps
    limit = float(f["limit"])
    last = run.command[run.t >= run.t[-1] - 0.5]  # the last 0.5 s, long after the last step
    assert math.isclose(last.max(), limit) and math.isclose(last.min(), -limit), (
        last.min(),
        last.max(),
    )


def test_readme_ma_hori_paper(paper: Sim) -> None:
    f = figures("README.md", PAPER)
    cfg = paper.cfg
    assert cfg.controller.kp == float(f["kp"])
    check("saturated cycles, %", 100 * paper.saturation_share, f["sat"])
    m = cfg.rig.model
    check("2J/T of the rigid body", 2 * (m.jm + m.jg + m.jl) / cfg.timing.period_s, f["kp_max"])
    assert cfg.controller.kp > float(f["kp_max"])
    (step,) = paper.steps
    assert paper.true_speed.max() < step["setpoint"], "it does reach the setpoint"
    assert step["settling_time_s"] == {"2%": None, "5%": None}


def test_readme_dulf_dc_motor(dulf: Sim) -> None:
    f = figures("README.md", DULF)
    (step,) = dulf.steps
    check("setpoint, rad/s", step["setpoint"], f["setpoint"])
    # "without overshoot": never above the setpoint, and 0.0 % at the 0.1 % `hil sim` prints
    # (relative to the final value, 0.02 rad/s below the setpoint, it is a few 1e-3 %)
    assert step["overshoot_setpoint_pct"] == 0.0, step["overshoot_setpoint_pct"]
    check("overshoot, %", step["overshoot_pct"], "0.0")
    check("rise time, s", step["rise_time_s"], f["rise"])
    check("settling time, s", step["settling_time_s"][f"{f['band']}%"], f["ts"])
    assert dulf.saturation_share == 0.0


def test_readme_make_demo_duration() -> None:
    f = figures("README.md", DEMO)
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^demo:.*\n\t\$\(VENV\)/bin/hil sim\s*$", makefile, re.M), "demo changed"
    from hil.config import DEFAULT_CONFIG

    assert DEFAULT_CONFIG.name == f["config"]
    assert load_config(DEFAULT_CONFIG).duration_s == float(f["duration"])  # a config value: exact


# --- bus load: docs/daemon.md and docs/design.md ----------------------------------------

BUS_LOAD = (
    r"At 1 ms and 1 Mbit/s: (?P<nominal>" + NUM + r") % nominal, (?P<worst>" + NUM + r") % "
    r"worst case"
)


@pytest.mark.parametrize("name", ["docs/daemon.md", "docs/design.md"])
def test_bus_load(name: str, stable: Sim) -> None:
    f = figures(name, BUS_LOAD)
    cfg = stable.cfg
    assert cfg.timing.period_s == 1e-3 and stable.result.bus_load.bitrate == 1_000_000
    load = stable.result.bus_load  # what `hil sim --json` reports as bus_load
    check("nominal bus load, %", 100 * load.load, f["nominal"])
    check("worst-case bus load, %", 100 * load.load_worst, f["worst"])


# --- docs/plant.md: the linear models ---------------------------------------------------


def _model_info_block(name: str) -> tuple[list[str], list[str]]:
    """(command, output lines) of the fenced ``$ hil model info`` block in ``name``."""
    lines = (ROOT / name).read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("$ hil model info "))
    end = next(i for i in range(start, len(lines)) if lines[i].startswith("```"))
    return lines[start][2:].split()[1:], lines[start + 1 : end]


def test_plant_md_model_info_block_is_the_commands_output() -> None:
    """Each output line quoted under ``$ hil model info ...`` is a line the command prints."""
    args, quoted = _model_info_block("docs/plant.md")
    assert quoted
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(args) in (0, None)
    printed = out.getvalue().splitlines()
    missing = [line for line in quoted if line not in printed]
    assert not missing, f"docs/plant.md quotes lines `hil {' '.join(args)}` does not print:\n" + (
        "\n".join(missing) + "\n--- it prints:\n" + out.getvalue()
    )


MODULAR = (
    r"With every module attached \(`configs/(?P<config>[\w.]+)`\) the closed-gap model has a "
    r"resonance at (?P<res>" + NUM + r") rad/s, an anti-resonance at (?P<anti>" + NUM + r") "
    r"rad/s and DC gain (?P<dc>" + NUM + r") rad/s per unit \((?P<w>" + NUM + r") rad/s needs "
    r"u = (?P<u>" + NUM + r") instead of the bare motor's (?P<u0>" + NUM + r")\)"
)
DC_MOTOR = (
    r"Speed = k / \(T s \+ 1\) x input, k = (?P<k>" + NUM + r") rad/s per unit, "
    r"T = (?P<tau_ms>" + NUM + r") ms\."
)


def test_plant_md_modular_servo_resonances_and_dc_gain() -> None:
    f = figures("docs/plant.md", MODULAR)
    info = cli_json("model", "info", str(CONFIGS / f["config"]), "--json")
    bare = cli_json("model", "info", str(CONFIGS / "dulf_dc_motor.yaml"), "--json")
    assert info["rigid_body_modes"] == 0
    (res,) = info["resonances_rad_s"]
    (anti,) = info["antiresonances_rad_s"]
    check("resonance, rad/s", res, f["res"])
    check("anti-resonance, rad/s", anti, f["anti"])
    check("DC gain, rad/s per unit", info["dc_gain"], f["dc"])
    check("input for the speed, with modules", float(f["w"]) / info["dc_gain"], f["u"])
    check("input for the speed, bare motor", float(f["w"]) / bare["dc_gain"], f["u0"])


def test_plant_md_dc_motor_gain_and_time_constant() -> None:
    f = figures("docs/plant.md", DC_MOTOR)
    info = cli_json("model", "info", str(CONFIGS / "dulf_dc_motor.yaml"), "--json")
    (pole,) = info["poles"]
    check("DC gain, rad/s per unit", info["dc_gain"], f["k"])
    check("time constant, ms", -1e3 / pole, f["tau_ms"])


# --- docs/logging.md: sizes -------------------------------------------------------------

SIZES = (
    r"File size at 1 kHz, zstd, 0\.5 s chunks, noisy values: \*\*(?P<zstd_frames_gbh>" + NUM + r")"
    r" GB per hour\*\* with every frame \(/hil/cycle \+ /can/rx \+ /can/tx, (?P<zstd_frames_bpc>"
    + NUM
    + r") bytes per cycle\), (?P<zstd_gbh>"
    + NUM
    + r") GB per hour for /hil/cycle alone; lz4 (?P<lz4_frames_gbh>"
    + NUM
    + r") GB/h, uncompressed (?P<none_frames_gbh>"
    + NUM
    + r") GB/h\."
)
SIM_LOG = (
    r"A (?P<duration>" + NUM + r") s `hil sim` log \(which adds /plant/state at 1 kHz, heartbeats "
    r"and stats\) took (?P<bpc>" + NUM + r") bytes per cycle, (?P<gbh>" + NUM + r") GB per hour\. "
    r"The free-space check uses (?P<est>" + NUM + r") bytes per cycle \((?P<est_nf>" + NUM + r")"
    r" without frames\) with a factor (?P<margin>" + NUM + r") margin\."
)
README_GBH = r"At 1 kHz with every frame a log takes about (?P<gbh>" + NUM + r") GB per hour;"
RING = r"the shared ring is (?P<ring>" + NUM + r") bytes per record"
#: A `hil sim` log holds wall-clock fields (compute_us, cycle_us, the stats): their digits,
#: and so the compressed size, differ from run to run (372-374 bytes per cycle in three runs
#: on the development VM): the sim-log figures are checked to 3 %, not to the last digit.
SIM_LOG_REL_TOL = 0.03


@pytest.fixture(scope="module")
def sim_log() -> dict:
    """A `hil sim` (default config, process writer, zstd) of the documented length, logged."""
    f = figures("docs/logging.md", SIM_LOG)
    with tempfile.TemporaryDirectory(prefix="hil_figures_") as d:
        s = cli_json("sim", "--duration", f["duration"], "--json", "-q", "--log-dir", d)
        size = Path(s["log"]).stat().st_size
    assert s["log_complete"] and s["log_dropped"] == 0
    return {"bytes_per_cycle": size / s["cycles"], "summary": s}


def test_logging_md_hil_sim_log_size(sim_log: dict) -> None:
    f = figures("docs/logging.md", SIM_LOG)
    bpc = sim_log["bytes_per_cycle"]
    assert math.isclose(bpc, float(f["bpc"]), rel_tol=SIM_LOG_REL_TOL), (bpc, f["bpc"])
    gbh = bpc * 3600 / 1e-3 / 1e9  # 1 kHz
    assert math.isclose(gbh, float(f["gbh"]), rel_tol=SIM_LOG_REL_TOL), (gbh, f["gbh"])
    # README: "about 1 GB per hour", to its one significant figure
    check("README GB per hour", gbh, figures("README.md", README_GBH)["gbh"])


def test_logging_md_free_space_figures_are_the_checks() -> None:
    """The per-cycle figures and margin the text gives are what ``expected_log_bytes`` uses."""
    f = figures("docs/logging.md", SIM_LOG)
    for frames, written in ((True, f["est"]), (False, f["est_nf"])):
        e1 = sink_mod.expected_log_bytes(10.0, frames=frames)
        e2 = sink_mod.expected_log_bytes(20.0, frames=frames)
        per_cycle_with_margin = (e2 - e1) / 10_000
        check(
            "estimate per cycle with margin",
            per_cycle_with_margin,
            str(float(written) * float(f["margin"])),
        )
    check("margin", sink_mod.SPACE_MARGIN, f["margin"])
    check(
        "ring bytes per record",
        sink_mod.RING_BYTES_PER_RECORD,
        figures("docs/logging.md", RING)["ring"],
    )


def test_logging_md_file_sizes_by_compression(tmp_path: Path) -> None:
    """bench/bench_mcaplog.py's size measurement (10 s of noisy records, as `make bench`)."""
    from bench.bench_mcaplog import bench_size

    f = figures("docs/logging.md", SIZES)
    c = bench_size(tmp_path, np.random.default_rng(6), 10.0)
    mb_h = {
        k.removeprefix("MB/hour "): float(v.split()[0])
        for k, v in c.extra.items()
        if k.startswith("MB/hour ")
    }
    check("zstd + frames, GB/h", mb_h["zstd+frames"] / 1e3, f["zstd_frames_gbh"])
    check("zstd + frames, bytes/cycle", mb_h["zstd+frames"] * 1e6 / 3.6e6, f["zstd_frames_bpc"])
    check("zstd, /hil/cycle alone, GB/h", mb_h["zstd"] / 1e3, f["zstd_gbh"])
    check("lz4 + frames, GB/h", mb_h["lz4+frames"] / 1e3, f["lz4_frames_gbh"])
    check("uncompressed + frames, GB/h", mb_h["none+frames"] / 1e3, f["none_frames_gbh"])
