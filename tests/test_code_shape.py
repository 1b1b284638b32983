"""Code shape rules that ruff does not state: no function on the daemon path over 80 lines.

ruff's C901 (complexity 12) and PLR0915 (50 statements) run everywhere (pyproject.toml);
this adds the line limit for the code a 1 kHz cycle runs through, so that each function
there reads in one screen.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MAX_LINES = 80
#: the daemon path: the loop and its parts, the rig protocol, the emulator, the log writer
DAEMON_PATH = (
    "hil/daemon",
    "hil/mcapio/sink.py",
    "hil/mcapio/ring.py",
    "hil/mcapio/pump.py",
    "hil/mcapio/filewriter.py",
    "hil/mcapio/mcapwriter.py",
    "hil/mcapio/writer_proc.py",
    "hil/mcapio/can_plugin.py",
    "hil/commands/run.py",
    "hil/commands/sim.py",
    "hil/commands/common.py",
    "hil/commands/emulate.py",
    "hil/control",
    "drivers",
    "plant_emulator/emulator.py",
    "plant_emulator/cia402_drive.py",
    "hil/mcapio/live.py",
    "hil/replay/play.py",
)


def _files() -> list[Path]:
    out: list[Path] = []
    for entry in DAEMON_PATH:
        path = ROOT / entry
        out.extend(sorted(path.rglob("*.py")) if path.is_dir() else [path])
    return out


def _long_functions(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return [
        f"{path.relative_to(root)}:{node.lineno} {node.name}() is "
        f"{node.end_lineno - node.lineno + 1} lines"
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_LINES
    ]


def test_the_daemon_path_exists() -> None:
    missing = [e for e in DAEMON_PATH if not (ROOT / e).exists()]
    assert not missing, f"DAEMON_PATH names files that do not exist: {missing}"


@pytest.mark.parametrize("path", _files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_function_on_the_daemon_path_is_longer_than_80_lines(path: Path) -> None:
    assert not _long_functions(path), "split it: " + "; ".join(_long_functions(path))


def test_the_rule_catches_a_long_function_and_passes_a_short_one(tmp_path: Path) -> None:
    def source(lines: int) -> str:
        return "def f():\n" + "\n".join(f"    x{i} = {i}" for i in range(lines - 1)) + "\n"

    (tmp_path / "long.py").write_text(source(MAX_LINES + 1))
    (tmp_path / "short.py").write_text(source(MAX_LINES))
    assert _long_functions(tmp_path / "long.py", tmp_path) == ["long.py:1 f() is 81 lines"]
    assert _long_functions(tmp_path / "short.py", tmp_path) == []
