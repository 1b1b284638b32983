"""python-can's own reader/writer battery run against the ``.mcap`` plugin.

python-can checks each of its log formats with ``ReaderWriterTest`` (its
``test/logformats_test.py``): every frame kind written and read back through a path and a
file object, with ``stop()`` and as a context manager, files closed afterwards, and append
mode. The battery ships in python-can's sdist only (not the wheel) and is LGPL, so it is
fetched, never copied into this repository: ``pip download`` of the sdist of the installed
python-can version, checked against the sha256 pinned in ``tests/data/python_can_sdist.sha256``
and cached in ``~/.cache/hil-fo/python-can-battery`` (``$XDG_CACHE_HOME`` honoured). The
battery's code is extracted from the verified archive on every run, into a temporary folder.

Without PyPI the module skips, saying why; with ``HIL_REQUIRE_PYPI=1`` (the full suite) that
is a failure. A checksum mismatch always fails; a python-can release newer than the pins skips, saying
how to pin it (no unverified code runs, and a new release does not break CI).
"""

from __future__ import annotations

import atexit
import hashlib
import importlib
import importlib.util
import logging
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from types import ModuleType

import can
import pytest

from hil.mcapio.can_plugin import MCAPReader, MCAPWriter

PIN_FILE = Path(__file__).parent / "data" / "python_can_sdist.sha256"
PACKAGE = "hil_pycan_battery"  # the extracted test/ folder is imported as this package
PIP_TIMEOUT_S = 300


def pinned_sha256() -> dict[str, str]:
    """sdist file name -> sha256, from the pin file (``sha256sum`` format)."""
    out = {}
    for line in PIN_FILE.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            digest, name = line.split()
            out[name] = digest.lower()
    return out


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hil-fo" / "python-can-battery"


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _unavailable(why: str) -> None:
    """Skip (no PyPI here), or fail where the suite must run the battery."""
    msg = f"python-can's reader/writer battery not run: {why}"
    if os.environ.get("HIL_REQUIRE_PYPI"):
        pytest.fail(msg + " (HIL_REQUIRE_PYPI is set)", pytrace=False)
    pytest.skip(msg, allow_module_level=True)


def _download(version: str, sha256: str, dest: Path) -> None:
    """``pip download`` the sdist of python-can ``version`` to ``dest`` (atomic rename).

    pip checks ``sha256`` (``--require-hashes``) before it builds the sdist's metadata, so no
    code from an archive that is not the pinned one runs; a mismatch fails, never skips.
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent) as tmp:
        req = Path(tmp) / "requirements.txt"
        req.write_text(f"python-can=={version} --hash=sha256:{sha256}\n")
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary",
               "python-can", "--require-hashes", "--disable-pip-version-check", "-q",
               "-d", tmp, "-r", str(req)]  # fmt: skip
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=PIP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            _unavailable(f"`pip download python-can=={version}` took over {PIP_TIMEOUT_S} s")
        got = Path(tmp) / dest.name
        out = (r.stderr or r.stdout).strip()
        if "DO NOT MATCH THE HASHES" in out:
            pytest.fail(
                f"PyPI's python-can {version} sdist is not the pinned one:\n{out}", pytrace=False
            )
        if r.returncode != 0 or not got.exists():
            tail = "\n".join(out.splitlines()[-3:])
            _unavailable(f"`pip download python-can=={version}` failed: {tail}")
        os.replace(got, dest)


def verified_sdist() -> Path:
    """The cached sdist of the installed python-can, its sha256 checked against the pin."""
    version = can.__version__
    name = f"python_can-{version}.tar.gz"
    pins = pinned_sha256()
    if name not in pins:  # a python-can release newer than the pins: no unverified code runs
        pytest.skip(
            f"SKIPPED: python-can {version} is installed but {PIN_FILE} pins only "
            f"{sorted(pins)}: pin the new battery: `pip download --no-deps --no-binary "
            f"python-can python-can=={version}` and add `sha256sum {name}` to that file",
            allow_module_level=True,
        )
    path = cache_dir() / name
    if not (path.exists() and sha256_of(path) == pins[name]):
        _download(version, pins[name], path)
    digest = sha256_of(path)
    if digest != pins[name]:
        pytest.fail(f"{path}: sha256 {digest}, pinned {pins[name]} ({PIN_FILE})", pytrace=False)
    return path


def _extract_tests(sdist: Path, into: Path) -> Path:
    """The sdist's ``test/`` folder (the battery and its data) extracted under ``into``."""
    top = sdist.name.removesuffix(".tar.gz")
    with tarfile.open(sdist) as tar:
        members = [m for m in tar.getmembers() if m.name.startswith(f"{top}/test/")]
        tar.extractall(into, members=members, filter="data")
    return into / top / "test"


def load_battery() -> ModuleType:
    """python-can's ``logformats_test`` module, imported from the verified sdist."""
    try:
        import parameterized  # noqa: F401  (the battery's module imports it)
    except ImportError:
        pytest.fail("the battery needs `parameterized` (the project's test extra)", pytrace=False)
    scratch = Path(tempfile.mkdtemp(prefix="hil-pycan-battery-"))
    atexit.register(shutil.rmtree, scratch, True)
    folder = _extract_tests(verified_sdist(), scratch)
    spec = importlib.util.spec_from_file_location(
        PACKAGE, folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    assert spec is not None and spec.loader is not None
    package = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = package
    spec.loader.exec_module(package)
    root = logging.getLogger()
    saved = root.level, list(root.handlers)
    try:  # the module calls logging.basicConfig(level=DEBUG): keep the suite's logging as it is
        return importlib.import_module(f"{PACKAGE}.logformats_test")
    finally:
        root.setLevel(saved[0])
        root.handlers[:] = saved[1]


BATTERY = load_battery()


def reader_writer_test() -> type:
    """``ReaderWriterTest`` (the module deletes its name; python-can's own subclasses keep it)."""
    return next(c for c in BATTERY.TestBlfFileFormat.__mro__ if c.__name__ == "ReaderWriterTest")


class TestMcapFileFormat(reader_writer_test()):
    """The battery, as python-can runs it for BLF: binary file, every frame kind, append."""

    def _setup_instance(self) -> None:
        super()._setup_instance_helper(
            MCAPWriter,
            MCAPReader,
            binary_file=True,
            check_remote_frames=True,
            check_error_frames=True,
            check_fd=True,
            check_comments=False,  # the writer has no log_event (comments are not frames)
            test_append=True,
            allowed_timestamp_delta=0.0,  # the JSON float is the timestamp, exactly
            preserves_channel=True,  # int and str channels come back as they went in
        )


def test_battery_comes_from_the_pinned_sdist() -> None:
    """What ran is python-can's file from the archive whose sha256 is pinned."""
    sdist = cache_dir() / f"python_can-{can.__version__}.tar.gz"
    assert sha256_of(sdist) == pinned_sha256()[sdist.name]
    assert Path(BATTERY.__file__).name == "logformats_test.py"
    assert Path(BATTERY.__file__).parent.name == "test"


def test_suffix_variants_reach_the_plugin() -> None:
    """The battery's extension check (``.MCAP``, ``.mCaP``, ``x.ext.mcap``) for ``.mcap``."""
    can.io.logger._update_writer_plugins()
    can.io.player._update_reader_plugins()
    assert can.io.MESSAGE_WRITERS[".mcap"] is MCAPWriter
    assert can.io.MESSAGE_READERS[".mcap"] is MCAPReader
    BATTERY.ReaderWriterExtensionTest()._test_extension(".mcap")
