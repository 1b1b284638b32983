"""Hostile numbers for the numeric CLIs: `hil design ...` and `hil model info --json`.

Strict JSON (no NaN/Infinity tokens: non-finite values are null), impossible arguments
refused up front with status 2 and a message naming the option, a design whose result is
not finite an error rather than a silent NaN, and bounded work for --order and --memory.
Output paths that cannot be written (a folder, a file in the path) are a config error naming
the option (status 2), as the log folder is (tests/test_log_hostile.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hil.commands.design import MAX_MEMORY, MAX_ORDER

DULF_PLANT = ["--plant-gain", "194", "--plant-tau", "0.06025"]
DULF = [*DULF_PLANT, "--wgc", "3", "--alpha", "0.95", "--k", "0.95"]


def _hil(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=timeout
    )


def _design(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return _hil("design", *args, timeout=timeout)


def _reject(name: str):
    raise ValueError(f"not JSON: {name}")


def strict_json(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity (Python's json accepts them)."""
    return json.loads(text, parse_constant=_reject)


def _refused(r: subprocess.CompletedProcess, *words: str, status: tuple[int, ...] = (2,)) -> None:
    assert r.returncode in status, (r.returncode, r.stdout[-400:], r.stderr[-400:])
    assert "Traceback" not in r.stderr, r.stderr
    assert "NaN" not in r.stdout and "Infinity" not in r.stdout, r.stdout
    for w in words:
        assert w in r.stderr, r.stderr


# ---- strict JSON -----------------------------------------------------------------------


def test_no_gain_crossover_in_range_is_null_not_nan() -> None:
    # T = 1 ns: the Kessler loop crosses over near 1/(2T), far above the 1e6 rad/s grid
    r = _design("kessler", "--plant-gain", "194", "--plant-tau", "1e-9", "--json")
    assert r.returncode == 0, r.stderr
    d = strict_json(r.stdout)
    assert d["phase_margin_deg"] is None and d["gain_crossover_rad_s"] is None
    assert d["ti"] == pytest.approx(2 * 194 * 1e-9)


def test_papers_designs_are_strict_json() -> None:
    for args in (
        ["fopi", *DULF, "--approx", "crone1", "--band", "0.3", "30"],
        ["kessler", *DULF_PLANT],
        ["cdm", "--jm", "0.0007", "--jg", "0.0034", "--jl", "0.0029", "--ks", "198.49"],
        ["approx", "--exponent", "-0.95", "--memory", "200"],
    ):
        r = _design(*args, "--json")
        assert r.returncode == 0, r.stderr
        strict_json(r.stdout)


# ---- non-finite results are errors -----------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["fopi", *DULF, "--approx", "crone1", "--band", "1e-300", "1e300"],  # NaN num/den
        ["fopi", *DULF, "--approx", "oustaloup", "--band", "1e-300", "1e300"],
        ["fopi", "--plant-gain", "1e-320", *DULF[2:]],  # Kp NaN, Ki inf
        ["kessler", "--plant-gain", "1e300", "--plant-tau", "1e300"],  # Ti = inf
        ["kessler", "--plant-gain", "1e-300", "--plant-tau", "1e-300"],  # Ti = 0: 1/0
        ["cdm", "--jm", "1e300", "--jg", "1e300", "--jl", "1e300", "--ks", "1e300"],
        ["approx", "--exponent", "-0.95", "--period", "1e-300", "--memory", "100"],
    ],
)
def test_a_result_that_is_not_finite_is_an_error(args: list[str]) -> None:
    for extra in ([], ["--json"]):
        r = _design(*args, *extra)
        _refused(r, f"hil design {args[0]}: infeasible", status=(1, 2))


@pytest.mark.parametrize(
    "args, option",
    [
        (["fopi", *DULF_PLANT, "--wgc", "1e300", "--alpha", "0.95", "--k", "0.95"], "--wgc"),
        (["fopi", *DULF_PLANT, "--wgc", "1e300", "--alpha", "0", "--k", "0.95"], "--wgc"),
        (["fopi", *DULF_PLANT, "--wgc", "1e-300", "--alpha", "1.5", "--k", "0.95"], "--wgc"),
        (["fopi", *DULF_PLANT, "--wgc", "3", "--alpha", "nan", "--k", "0.95"], "--alpha"),
        (["fopi", *DULF_PLANT, "--wgc", "3", "--alpha", "0", "--k", "0.95"], "--alpha"),
        (["fopi", *DULF_PLANT, "--wgc", "inf", "--alpha", "0.95", "--k", "0.95"], "--wgc"),
        (["fopi", *DULF, "--approx", "crone1", "--order", "0"], "--order"),
        (["fopi", *DULF, "--approx", "crone1", "--order", "100000"], "--order"),
        (["fopi", *DULF, "--approx", "crone1", "--band", "0", "30"], "--band"),
        (["fopi", *DULF, "--approx", "crone1", "--band", "0.3", "inf"], "--band"),
        (["kessler", "--plant-gain", "nan", "--plant-tau", "0.06"], "--plant-gain"),
        (["cdm", "--jm", "0", "--jg", "1", "--jl", "1", "--ks", "1"], "--jm"),
        (["approx", "--exponent", "-0.95", "--period", "0"], "--period"),
        (["approx", "--exponent", "-0.95", "--period", "-1"], "--period"),
        (["approx", "--exponent", "-0.95", "--period", "nan"], "--period"),
        (["approx", "--exponent", "-0.95", "--order", "100000"], "--order"),
        (["approx", "--exponent", "-0.95", "--memory", "1000000000"], "--memory"),
        (["approx", "--exponent", "-0.95", "--memory", "0"], "--memory"),
        (["approx", "--exponent", "inf"], "--exponent"),
        (["approx", "--exponent", "-0.95", "--prewarp", "-3"], "--prewarp"),
    ],
)
def test_impossible_arguments_exit_2_fast_naming_the_option(args: list[str], option: str) -> None:
    r = _design(*args, "--json", timeout=30)
    _refused(r, option)


def test_order_and_memory_at_their_bounds_finish() -> None:
    top = str(MAX_ORDER)
    r = _design("approx", "--exponent", "-0.95", "--order", top, "--memory", "200", "--json")
    assert r.returncode == 0, r.stderr
    assert len(strict_json(r.stdout)) == 8
    r = _design("fopi", *DULF, "--approx", "oustaloup", "--order", top, "--json")
    assert r.returncode == 0, r.stderr
    strict_json(r.stdout)


def test_help_states_the_ranges() -> None:
    r = _design("approx", "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert f"1..{MAX_ORDER}" in text and f"1..{MAX_MEMORY}" in text and "null" in text


# ---- hil model info --------------------------------------------------------------------


def _rig_config(tmp_path: Path, **model) -> Path:
    cfg = yaml.safe_load(Path("configs/ma_hori_stable.yaml").read_text())
    cfg["rig"]["model"].update(model)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.parametrize(
    "model",
    [
        {"kg": 1e300},  # LinAlgError in the zeros' generalised eigenvalues
        {"kg": 1e200},
        {"ks": 1e300},  # NaN coefficients
        {"jm": 1e-300},
        {"bm": 1e300},
    ],
)
def test_model_info_out_of_floating_point_range_is_a_config_error(tmp_path, model) -> None:
    path = _rig_config(tmp_path, **model)
    for extra in ([], ["--json"]):
        r = _hil("model", "info", str(path), *extra)
        _refused(r, "rig.model")


def test_model_info_json_is_strict(tmp_path) -> None:
    for cfg in sorted(Path("configs").glob("*.yaml")):
        r = _hil("model", "info", str(cfg), "--json")
        assert r.returncode == 0, r.stderr
        strict_json(r.stdout)


@pytest.mark.parametrize("model", [{"kg": 1e300}, {"cg": 1e200}, {"ks": 1e300}, {"jg": 1e-300}])
def test_model_info_beyond_the_config_bounds_is_a_config_error(model) -> None:
    """In process, past the loader's bounds: LinAlgError or NaN become a ConfigError."""
    from dataclasses import replace

    from hil.commands.model import model_info
    from hil.config import load_config
    from hil.schema import ConfigError
    from plant_emulator.models import chain_from_params

    cfg = load_config("configs/ma_hori_stable.yaml")
    chain = chain_from_params(replace(cfg.rig.model, **model), cfg.rig.drive)
    with pytest.raises(ConfigError, match="rig.model"):
        model_info(chain)


# ---- output paths that cannot be written ------------------------------------------------


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    """A real 0.2 s `hil sim` log, for the commands that read one."""
    from hil.cli import main

    d = tmp_path_factory.mktemp("log")
    assert main(["sim", "--duration", "0.2", "-q", "--log-dir", str(d)]) == 0
    (log,) = d.glob("*.mcap")
    return log


IDENTIFY = ["identify", "dulf_dc_motor", "--excite", "step", "--sim", "--no-log", "-q"]
UNWRITABLE = [
    (["dbc", "-o", "{dir}"], "-o"),
    (["dbc", "-o", "{file}/x.dbc"], "-o"),
    (["config", "schema", "-o", "{dir}"], "-o"),
    (["config", "schema", "-o", "{file}/x.json"], "-o"),
    (["log", "recover", "{log}", "-o", "{file}/x.mcap"], "-o"),
    (["log", "export", "{log}", "--csv", "{file}/sub"], "--csv"),
    (["report", "{log}", "--out", "{file}/sub"], "--out"),
    ([*IDENTIFY, "--duration", "1", "--out", "{dir}"], "--out"),
]


@pytest.mark.parametrize(
    ("argv", "option"), UNWRITABLE, ids=[" ".join(a[:2]) + " " + a[-1] for a, _ in UNWRITABLE]
)
def test_an_output_path_that_cannot_be_written_is_a_config_error(
    tmp_path, capsys, short_log, argv, option
) -> None:
    """A folder where a file goes, or a file where a folder of the path goes: status 2, one
    line naming the option (issue 13 defect 3: IsADirectoryError and
    NotADirectoryError ended these with status 1), the file in the way untouched."""
    from hil.cli import main

    (tmp_path / "a_file").write_text("in the way")
    (tmp_path / "a_dir").mkdir()
    names = {
        "dir": str(tmp_path / "a_dir"),
        "file": str(tmp_path / "a_file"),
        "log": str(short_log),
    }
    args = [a.format(**names) for a in argv]
    capsys.readouterr()
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and f"config error: {option} = " in err, err
    assert "cannot be written" in err and "Traceback" not in err, err  # the path: cut at 80
    assert (tmp_path / "a_file").read_text() == "in the way"
    assert list((tmp_path / "a_dir").iterdir()) == []
