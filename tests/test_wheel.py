"""The project builds a wheel that installs and runs anywhere: a fresh venv, an empty folder.

The wheel is built offline (``pip wheel --no-deps --no-build-isolation``, setuptools from the
``test`` extra) from a copy of the checkout, so the build's ``build/`` and ``*.egg-info``
never land in the working tree (a stale ``build/lib`` would also leak removed files into a
later wheel).

The new venv is made without pip (``venv --without-pip``, seconds faster); this venv's pip
installs the wheel into it (``pip --python NEW install --no-deps``). Its dependencies come
from this venv through a ``.pth`` file in the new site-packages that lists this venv's
site-packages directory: nothing is downloaded again (there may be no network), and unlike
``--no-index --find-links`` it needs no wheel of every dependency at hand. A ``.pth`` path
line only appends that directory to ``sys.path``; the ``.pth`` files inside it are not
processed, so this venv's editable install (a finder that maps ``hil`` to the checkout) stays
inactive, and the new site-packages comes first: ``hil`` is the wheel's, which the test
asserts, along with every command a user runs first, each from an empty folder.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
#: what the copy of the checkout leaves out: VCS, venvs, build output, caches, logs
SKIP = {".git", ".venv", "build", "dist", "__pycache__", "logs", ".pytest_cache", ".ruff_cache"}
SKIP |= {".hypothesis", ".vcan-reports", "results"}
TIMEOUT = 120


def _ignore(folder: str, names: list[str]) -> set[str]:
    return {n for n in names if n in SKIP or n.endswith(".egg-info")}


def _check(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT, **kw)
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
    return r


def test_package_list_covers_every_package_folder() -> None:
    """pyproject lists packages by hand (for the configs mapping): no folder may be missed."""
    tool = PYPROJECT["tool"]["setuptools"]
    listed = set(tool["packages"])
    mapped = tool["package-dir"]
    on_disk = {
        ".".join(d.relative_to(ROOT).parts)
        for top in ("hil", "drivers", "plant_emulator")
        for d in [ROOT / top, *(ROOT / top).rglob("*")]
        if d.is_dir() and d.name != "__pycache__" and any(d.glob("*.py"))
    }
    assert listed - set(mapped) == on_disk
    assert mapped == {"hil_configs": "configs"}
    assert tool["package-data"]["hil_configs"] == ["*.yaml"]
    assert any((ROOT / "configs").glob("*.yaml")) and (ROOT / "drivers" / "rig.dbc").is_file()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    import setuptools

    if int(setuptools.__version__.split(".")[0]) < 77:
        pytest.fail(f"setuptools {setuptools.__version__} < 77: pip install -e '.[test]'")
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    shutil.copytree(ROOT, src, ignore=_ignore)
    out = base / "dist"
    _check(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation"]
        + ["--no-cache-dir", "-w", str(out), str(src)]
    )
    (built,) = out.glob("hil_fo-*.whl")
    return built


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory) -> Path:
    """A fresh venv outside the checkout with the wheel installed; returns its bin folder."""
    env_dir = tmp_path_factory.mktemp("venv") / "env"
    _check([sys.executable, "-m", "venv", "--without-pip", str(env_dir)])
    py = env_dir / "bin" / "python"
    _check(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps"]
        + ["--no-cache-dir", "--disable-pip-version-check", str(wheel)]
    )
    site = _check([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    outer = sysconfig.get_paths()["purelib"]
    Path(site.stdout.strip(), "_outer_venv_dependencies.pth").write_text(outer + "\n")
    return env_dir / "bin"


@pytest.fixture
def run(venv: Path, tmp_path: Path):
    """Run a command of the new venv in an empty folder; returns (result, folder)."""
    cwd = tmp_path / "empty"
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env |= {"PYTHONNOUSERSITE": "1", "PATH": f"{venv}{os.pathsep}{env.get('PATH', '')}"}

    def _run(*cmd: str, ok: bool = True) -> subprocess.CompletedProcess:
        exe = str(venv / cmd[0])
        r = subprocess.run(
            [exe, *cmd[1:]], cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT
        )
        if ok:
            assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
        return r

    _run.cwd = cwd
    return _run


def test_wheel_contents(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {f"hil_configs/{p.name}" for p in (ROOT / "configs").glob("*.yaml")}
    assert shipped <= names and "drivers/rig.dbc" in names and "hil_configs/__init__.py" in names
    assert "drivers/rig.layout.json" in names  # the DBC's cached layout (no cantools at start)
    assert not any(n.startswith(("tests/", "configs/", "bench/")) for n in names)
    (meta,) = (n for n in names if n.endswith(".dist-info/METADATA"))
    metadata = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: MIT" in metadata
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    requires = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    assert any("zstandard" in r for r in requires) and any("lz4" in r for r in requires)
    # matplotlib and foxglove-sdk only through the report/live extras, never a hard dependency
    hard = [r for r in requires if "extra ==" not in r]
    assert not any("matplotlib" in r or "foxglove" in r for r in hard)
    assert any("matplotlib" in r and 'extra == "report"' in r for r in requires)


def test_imports_come_from_the_new_venv(run, venv: Path) -> None:
    code = (
        "import json, hil, drivers, plant_emulator, hil_configs;"
        "from hil.config import CONFIG_DIR, DEFAULT_CONFIG;"
        "from drivers.protocol import DEFAULT_DBC;"
        "print(json.dumps([m.__file__ for m in (hil, drivers, plant_emulator, hil_configs)]"
        " + [str(CONFIG_DIR), str(DEFAULT_CONFIG), str(DEFAULT_DBC)]))"
    )
    paths = json.loads(run("python", "-c", code).stdout)
    env_dir = venv.parent.resolve()
    for p in paths:
        assert Path(p).resolve().is_relative_to(env_dir), (p, env_dir)
    assert all(Path(p).exists() for p in paths)


def test_sim_runs_the_shipped_default_and_logs_here(run) -> None:
    r = run("hil", "sim", "--duration", "0.5", "--json")
    s = json.loads(r.stdout)
    assert s["state"] == "finished", s
    assert Path(s["config"]).name == "ma_hori_stable.yaml"
    logs = list((run.cwd / "logs").glob("*.mcap"))
    assert len(logs) == 1 and logs[0].stat().st_size > 0, r.stderr
    assert (run.cwd / s["log"]).resolve() == logs[0].resolve()


def test_dbc_and_help_texts(run) -> None:
    r = run("hil", "dbc", "-o", "rig.dbc")
    text = (run.cwd / "rig.dbc").read_text()
    assert r.stdout == "" and 'BA_ "HilNodeId" 1;' in text and "BO_ 272 SYNC" in text
    assert run("hil", "dbc", "--node", "3").stdout.count("BO_ ") >= 6
    assert "--lockstep" in run("python", "-m", "plant_emulator", "--help").stdout
    assert "--lockstep" in run("hil", "emulate", "--help").stdout


def test_config_actions(run) -> None:
    listed = run("hil", "config", "list").stdout
    assert "ma_hori_stable" in listed and "dulf_dc_motor" in listed
    run("hil", "config", "init", "ma_hori_stable", "-o", "x.yaml")
    checked = run("hil", "config", "check", "x.yaml", "--json")
    assert json.loads(checked.stdout)["name"] == "ma_hori_stable"
    again = run("hil", "config", "init", "ma_hori_stable", "-o", "x.yaml", ok=False)
    assert again.returncode == 2 and "exists" in again.stderr
    no_readme = run("hil", "config", "reference", "--update-readme", ok=False)
    assert no_readme.returncode == 2 and "checkout" in no_readme.stderr, no_readme.stderr
    assert "Traceback" not in again.stderr + no_readme.stderr
    assert sorted(p.name for p in run.cwd.iterdir()) == ["x.yaml"]
