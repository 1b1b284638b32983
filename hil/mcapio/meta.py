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


# --- the log's own record: what its messages mean -------------------------------------------

#: the metadata record naming the file's schema version and time base
LOG_RECORD = "hil.log"
#: log times (and frame/event timestamps) are simulated ns from 0: a lockstep run
SIMULATED = "simulated"
#: log times are the wall clock (epoch ns), frame and event timestamps too
WALL = "wall"
TIME_BASES = (SIMULATED, WALL)


def time_base(lockstep: bool) -> str:
    """The time base of a run: simulated for a lockstep clock, the wall clock otherwise."""
    return SIMULATED if lockstep else WALL


def log_record(metadata: dict[str, dict[str, str]]) -> dict[str, str]:
    """The ``hil.log`` record of a file whose other records are ``metadata``: the schema
    version, and the time base its producer put in its ``run`` record (``time_base``; a
    producer that says none, such as python-can's logger, writes the wall clock)."""
    from hil.mcapio.schemas import LOG_SCHEMA_VERSION

    base = metadata.get("run", {}).get("time_base", WALL)
    if base not in TIME_BASES:
        raise ValueError(f"run metadata time_base = {base!r}: must be one of {TIME_BASES}")
    return {"schema_version": LOG_SCHEMA_VERSION, "time_base": base}


def with_log_record(metadata: dict[str, dict[str, str]] | None) -> dict[str, dict[str, str]]:
    """``metadata`` with its ``hil.log`` record first (kept when the caller gave one)."""
    metadata = dict(metadata or {})
    return {LOG_RECORD: metadata.pop(LOG_RECORD, None) or log_record(metadata), **metadata}


def log_info(metadata: dict[str, dict[str, str]]) -> tuple[str, str]:
    """(schema_version, time_base) of a file from its metadata (``LogReader.metadata()``).

    A file before ``hil.log`` (schema version "1": ``null`` for missing values) has its log
    times simulated when it came from ``hil sim`` or a lockstep emulator, else wall clock
    (its frame and event timestamps were the wall clock in every case)."""
    rec = metadata.get(LOG_RECORD)
    if rec:
        return rec.get("schema_version", "1"), rec.get("time_base", WALL)
    run = metadata.get("run", {})
    lockstep = run.get("role") == "hil sim" or run.get("plant_clock") == "lockstep"
    return "1", time_base(lockstep)
