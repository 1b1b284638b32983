"""Foxglove's MCAP reader, ``@mcap/core`` (what Foxglove Studio opens files with), under node.

``tests/foxglove/mcap-reader/`` holds the package.json, the package-lock.json that pins every
package and its sha512 (``npm ci`` checks them), and ``read.js``, which reads each file twice:
indexed (footer, summary CRC, chunk indexes) and as a stream (every chunk's CRC). zstd chunks
are decompressed by ``fzstd``, a JavaScript zstd decoder, as the Python side never touches
them. The packages are installed once into a cache outside the repository
(``$HIL_MCAP_JS_CACHE``, default ``.venv/mcap-js-reader`` of this checkout), redone when the
lock file changes.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

from tests import foxglove_parser

ROOT = Path(__file__).resolve().parent.parent
SOURCE = Path(__file__).resolve().parent / "foxglove" / "mcap-reader"
FILES = ("package.json", "package-lock.json", "read.js")


#: node or npm is missing: the test says so and is skipped
ReaderUnavailable = foxglove_parser.ParserUnavailable


def cache_dir() -> Path:
    return Path(os.environ.get("HIL_MCAP_JS_CACHE") or ROOT / ".venv" / "mcap-js-reader")


def installed() -> Path:
    """The cache folder with the pinned packages installed and ``read.js`` beside them."""
    npm = shutil.which("npm")
    if npm is None:
        raise ReaderUnavailable("npm is not installed (scripts/install_host_packages.sh)")
    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    lock = (SOURCE / "package-lock.json").read_bytes()
    stamp = cache / ".lock-sha256"
    for name in FILES:
        shutil.copyfile(SOURCE / name, cache / name)
    if not stamp.exists() or stamp.read_text() != hashlib.sha256(lock).hexdigest():
        subprocess.run(
            [npm, "ci", "--no-audit", "--no-fund", "--ignore-scripts", "--silent"],
            cwd=cache,
            check=True,
            capture_output=True,
            timeout=600,
        )
        stamp.write_text(hashlib.sha256(lock).hexdigest())
    return cache


def read(paths: list[Path]) -> list[dict]:
    """``read.js`` on each file: ``{"path", "indexed": {...} | {"error"}, "stream": ...}``."""
    cache = installed()
    out = foxglove_parser.run_node([str(cache / "read.js"), *map(str, paths)])
    return [json.loads(line) for line in out.splitlines()]
