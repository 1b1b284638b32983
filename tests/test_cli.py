"""The CLI skeleton: version, help, and subcommands that are not built yet."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil import __version__
from hil.cli import SUBCOMMANDS, _load_command


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=60
    )


def test_version() -> None:
    r = _hil("--version")
    assert r.returncode == 0 and __version__ in r.stdout


def test_help_lists_every_subcommand() -> None:
    r = _hil("--help")
    assert r.returncode == 0
    for name in SUBCOMMANDS:
        assert name in r.stdout


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_each_subcommand_answers_help_or_not_available(name: str) -> None:
    if _load_command(name) is None:
        r = _hil(name, "whatever", "--flag")
        assert r.returncode == 3
        assert "not available yet" in r.stderr and "Traceback" not in r.stderr
    else:
        r = _hil(name, "--help")
        assert r.returncode == 0, r.stderr
