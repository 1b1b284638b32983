"""File metadata: what a reader needs to trust or reproduce the figures in a log."""

from __future__ import annotations

import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

PROJECT_DIR = Path(__file__).resolve().parents[2]


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _blas() -> str:
    try:
        import numpy as np

        cfg = np.show_config(mode="dicts")
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        return f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except Exception:
        return "unknown"


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "not installed"


def git_revision(repo: Path = PROJECT_DIR) -> str:
    """``git describe --always --dirty`` of the project checkout, or '' when unknown."""
    if not (repo / ".git").exists():
        return ""
    try:
        out = subprocess.run(
            ["git", "-C", str(repo), "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def run_metadata() -> dict[str, str]:
    """Versions (project, Python, numpy and its BLAS, mcap, python-can), host, CPU, git."""
    from hil import __version__

    try:
        import numpy as np

        numpy_version = np.__version__
    except ImportError:
        numpy_version = "not installed"
    return {
        "project": "hil-fo",
        "project_version": __version__,
        "git_revision": git_revision(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "numpy": numpy_version,
        "blas": _blas(),
        "mcap": _version("mcap"),
        "python_can": _version("python-can"),
        "host": socket.gethostname(),
        "cpu": _cpu(),
        "cores": str(os.cpu_count()),
        "kernel": platform.release(),
        "platform": platform.platform(),
        "argv": " ".join(sys.argv),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
