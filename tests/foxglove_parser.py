"""Foxglove's JSON-schema parser, run under node: the pinned npm tarball, its hash checked.

``parseJsonSchema`` (the function Foxglove Studio runs on every channel whose schema
encoding is ``jsonschema``) comes from ``@foxglove/studio-base`` 1.48.0. The package ships
bundled JS only (webpack chunks under ``package/assets/``): the chunk with the worker that
reads MCAP files holds the function as one concatenated module,
``../mcap-support/src/parseJsonSchema.ts``; this helper cuts that module out (from its marker
to the next module) and ``tests/foxglove/parse.js`` runs it. Its one import,
``@protobufjs/base64``, serves ``contentEncoding: base64`` only, which no schema here uses.

The tarball is fetched once with ``npm pack`` into a cache outside the repository
(``$HIL_FOXGLOVE_CACHE``, default ``.venv/foxglove-cache`` of this checkout) and its sha512 is
checked against :data:`INTEGRITY` (the registry's ``dist.integrity``) before anything in it is
used; the extracted module is cached beside it under a name of that hash.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import subprocess
import tarfile
from pathlib import Path

PACKAGE = "@foxglove/studio-base"
VERSION = "1.48.0"
INTEGRITY = "sha512-EY8cYoHUm6VyTSVZBdfn5EJK2bRwTfAjH92H5wgAEcnKyeCUyKkxjgwbqO2jKwRJGa+7VPaEHHF167BzFh+N4A=="
TARBALL = "foxglove-studio-base-1.48.0.tgz"
MARKER = ";// CONCATENATED MODULE: ../mcap-support/src/parseJsonSchema.ts"
#: what follows the module in the bundle: the next module's header
MODULE_ENDS = ("\n// EXTERNAL MODULE:", "\n;// CONCATENATED MODULE:")
ROOT = Path(__file__).resolve().parent.parent
RUNNER = Path(__file__).resolve().parent / "foxglove" / "parse.js"


class ParserUnavailable(RuntimeError):
    """node or npm is missing: the test says so and is skipped."""


def cache_dir() -> Path:
    return Path(os.environ.get("HIL_FOXGLOVE_CACHE") or ROOT / ".venv" / "foxglove-cache")


def integrity_of(path: Path) -> str:
    """npm's ``sha512-<base64>`` of a file."""
    digest = hashlib.sha512(path.read_bytes()).digest()
    return "sha512-" + base64.b64encode(digest).decode()


def tarball() -> Path:
    """The pinned tarball, fetched on first use; a hash mismatch removes it and raises."""
    cache = cache_dir()
    path = cache / TARBALL
    if not path.exists():
        npm = shutil.which("npm")
        if npm is None:
            raise ParserUnavailable("npm is not installed (scripts/install_host_packages.sh)")
        cache.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            [npm, "pack", f"{PACKAGE}@{VERSION}", "--pack-destination", str(cache), "--silent"],
            check=True,
            capture_output=True,
            timeout=600,
        )
    got = integrity_of(path)
    if got != INTEGRITY:
        path.unlink()
        raise AssertionError(f"{path.name}: integrity {got}, pinned {INTEGRITY}")
    return path


def cut_module(text: str) -> str | None:
    """The parseJsonSchema module of a bundle chunk, or None when it is not in it."""
    start = text.find(MARKER)
    if start < 0:
        return None
    ends = [i for i in (text.find(e, start + len(MARKER)) for e in MODULE_ENDS) if i > 0]
    module = text[start : min(ends)] if ends else text[start:]
    return module if "function parseJsonSchema(" in module else None


def parser_source() -> Path:
    """The extracted module (cached under the tarball's hash)."""
    src = tarball()
    out = cache_dir() / f"parseJsonSchema-{hashlib.sha256(INTEGRITY.encode()).hexdigest()[:16]}.js"
    if out.exists():
        return out
    with tarfile.open(src, "r:gz") as tar:
        chunks = [m for m in tar.getmembers() if m.name.startswith("package/assets/")]
        for member in sorted((m for m in chunks if m.name.endswith(".js")), key=lambda m: m.size):
            f = tar.extractfile(member)
            module = cut_module(f.read().decode("utf-8", "replace")) if f else None
            if module:
                out.write_text(f"// from {PACKAGE}@{VERSION} {member.name}\n{module}")
                return out
    raise AssertionError(f"no {MARKER!r} in {src.name}")


def parse(channels: dict[str, dict]) -> dict[str, dict]:
    """Run the parser: ``{topic: {"name", "schema", "messages": [json text]}}`` ->
    ``{topic: {"datatypes": {type: [definitions]}, "decoded": [...]} | {"error": text}}``."""
    return json.loads(run_node([str(RUNNER), str(parser_source())], json.dumps(channels)))


def run_node(args: list[str], stdin: str = "") -> str:
    """``node ARGS`` with ``stdin``; its stdout (AssertionError with its stderr on failure)."""
    node = shutil.which("node")
    if node is None:
        raise ParserUnavailable("node is not installed (scripts/install_host_packages.sh)")
    proc = subprocess.run(
        [node, *args], input=stdin, capture_output=True, text=True, timeout=300, check=False
    )
    if proc.returncode != 0:
        raise AssertionError(f"node failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return proc.stdout
