"""The layering, written down and checked by reading the imports (``ast``, no import run).

Every ``import`` and ``from ... import`` in every ``.py`` file of a layer counts, at any
depth (inside functions and ``if TYPE_CHECKING:`` blocks too), and so does a call of
``importlib.import_module`` or ``__import__`` with a literal name. ``from a import b``
counts as importing both ``a`` and ``a.b``; relative imports are resolved.

    drivers          the wire: nothing from hil or plant_emulator
    hil.control      control laws: pure computation (no bus, no daemon, no log, no I/O, no clock)
    plant_emulator   the rig: may use drivers, hil.config and hil.mcapio, not the daemon or CLI
    hil.daemon.cycle the supervisor: sans I/O (no bus, no clock, no sink)
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: modules that do I/O, talk to other processes or read a clock: not in pure layers
IO_MODULES = (
    "socket",
    "select",
    "selectors",
    "asyncio",
    "ssl",
    "subprocess",
    "multiprocessing",
    "concurrent",
    "threading",
    "_thread",
    "signal",
    "os",
    "io",
    "shutil",
    "pathlib",
    "tempfile",
    "glob",
    "fcntl",
    "mmap",
    "ctypes",
    "logging",
    "sqlite3",
    "urllib",
    "http",
    "time",
    "datetime",
    "sched",
    "serial",
    "usb",
    "can",
    "cantools",
    "mcap",
    "zstandard",
    "yaml",
)


@dataclass(frozen=True)
class Contract:
    name: str
    files: tuple[str, ...]  #: globs relative to the repository root
    forbidden: tuple[str, ...]  #: module names; a submodule of one is forbidden too
    why: str


CONTRACTS = (
    Contract(
        "drivers-stand-alone",
        ("drivers/**/*.py",),
        ("hil", "plant_emulator"),
        "drivers is the wire layer the daemon and the emulator both build on",
    ),
    Contract(
        "control-is-pure",
        ("hil/control/**/*.py",),
        (
            "drivers",
            "hil.daemon",
            "hil.commands",
            "hil.cli",
            "hil.mcapio",
            "hil.config",  # controller_builder translates config; hil/control stays free of it
            "plant_emulator",
            *IO_MODULES,
        ),
        "hil/control is computation only: config, I/O and clocks stay in hil.daemon",
    ),
    Contract(
        "ident-is-pure",
        ("hil/ident/**/*.py",),
        (
            "drivers",
            "hil.daemon",
            "hil.commands",
            "hil.cli",
            "hil.mcapio",
            "hil.config",
            "plant_emulator",
            *IO_MODULES,
        ),
        "hil/ident is computation only (signals and fits): runs and logs stay in hil.commands",
    ),
    Contract(
        "replay-check-is-pure",
        ("hil/replay/check.py", "hil/replay/whatif.py"),
        ("can", "drivers.bus", "hil.daemon.loop", "hil.daemon.rig", *IO_MODULES),
        "the replay's comparison has no bus and no I/O: the command reads the log",
    ),
    Contract(
        "sweep-margins-are-pure",
        ("hil/sweep/margins.py",),
        ("can", "drivers.bus", "hil.daemon.loop", "hil.daemon.rig", "hil.mcapio", *IO_MODULES),
        "the sampled-loop margins are computation over the model and the law: no bus, no log",
    ),
    Contract(
        "emulator-not-on-the-daemon",
        ("plant_emulator/**/*.py",),
        ("hil.daemon", "hil.cli", "hil.commands"),
        "the emulator is the rig: it shares drivers and the config schema, not the daemon",
    ),
    Contract(
        "cycle-sans-io",
        ("hil/daemon/cycle.py",),
        (
            "can",
            "time",
            "hil.mcapio",
            "drivers.bus",
            "drivers.protocol",
            "hil.daemon.loop",
            "hil.daemon.rig",
            "hil.daemon.inprocess_rig",
            "hil.daemon.timing",
            "socket",
            "select",
            "threading",
            "asyncio",
            "subprocess",
            "signal",
            "datetime",
        ),
        "the supervisor has no bus, no clock and no sink (hil/daemon/cycle.py)",
    ),
)

#: (contract, file) pairs known to break a contract while someone reworks them
EXPECTED_BREAKS: dict[tuple[str, str], str] = {}


def module_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports(path: Path, text: str | None = None) -> Iterator[tuple[int, str, str]]:
    """``(line, module, source text)`` for every import in ``path`` (or ``text`` read as that
    file), nested ones included."""
    text = path.read_text() if text is None else text
    tree = ast.parse(text, str(path))
    package = module_of(path)
    if path.name != "__init__.py":
        package = package.rpartition(".")[0]
    lines = text.splitlines()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Import | ast.ImportFrom | ast.Call):
            continue
        src = lines[node.lineno - 1].strip()
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, src
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            yield node.lineno, mod, src
            for alias in node.names:
                if alias.name != "*":
                    yield node.lineno, f"{mod}.{alias.name}", src
        elif isinstance(node, ast.Call) and node.args:
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            arg = node.args[0]
            literal = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
            if name in ("import_module", "__import__") and literal:
                yield node.lineno, arg.value, src


def is_under(module: str, forbidden: str) -> bool:
    return module == forbidden or module.startswith(forbidden + ".")


def files_of(contract: Contract) -> list[Path]:
    out = {p for pattern in contract.files for p in ROOT.glob(pattern)}
    return sorted(p for p in out if p.is_file() and ".venv" not in p.parts)


def violations(contract: Contract, path: Path) -> list[str]:
    rel = path.relative_to(ROOT)
    found: dict[tuple[int, str], str] = {}  # one line per (line, forbidden module)
    for line, module, src in imports(path):
        hit = next((f for f in contract.forbidden if is_under(module, f)), None)
        if hit is not None and (line, hit) not in found:
            found[line, hit] = f"{rel}:{line}: `{src}` imports {module} (forbidden: {hit})"
    return [found[k] for k in sorted(found)]


def _cases():
    for contract in CONTRACTS:
        for path in files_of(contract):
            rel = str(path.relative_to(ROOT))
            marks = []
            why = EXPECTED_BREAKS.get((contract.name, rel))
            if why:
                marks.append(pytest.mark.xfail(strict=False, reason=why))
            yield pytest.param(contract, path, id=f"{contract.name}:{rel}", marks=marks)


@pytest.mark.parametrize(("contract", "path"), list(_cases()))
def test_layer_imports_keep_the_contract(contract: Contract, path: Path) -> None:
    bad = violations(contract, path)
    assert not bad, (
        f"layering contract {contract.name!r} ({contract.why}) broken:\n  " + "\n  ".join(bad)
    )


@pytest.mark.parametrize("contract", CONTRACTS, ids=lambda c: c.name)
def test_each_contract_covers_files(contract: Contract) -> None:
    """A contract whose globs match nothing would pass without checking anything."""
    assert files_of(contract), f"{contract.name}: no files match {contract.files}"


def test_import_reader_sees_nested_relative_and_dynamic_imports() -> None:
    """The checker itself: an import inside a function, a relative one, a dynamic one."""
    pkg = ROOT / "hil" / "control" / "x.py"  # a path in the package, for relative names
    text = (
        "import math\n"
        "def f():\n"
        "    import socket\n"
        "    from ..daemon import loop\n"
        "    from . import base\n"
        "    importlib.import_module('drivers.bus')\n"
        "class C:\n"
        "    def g(self):\n"
        "        from hil.mcapio.sink import NullSink\n"
    )
    found = {(line, mod) for line, mod, _ in imports(pkg, text)}
    assert (1, "math") in found and (3, "socket") in found
    assert (4, "hil.daemon") in found and (4, "hil.daemon.loop") in found
    assert (5, "hil.control.base") in found
    assert (6, "drivers.bus") in found
    assert (9, "hil.mcapio.sink") in found
    control = next(c for c in CONTRACTS if c.name == "control-is-pure")
    assert {m for _, m in found if any(is_under(m, f) for f in control.forbidden)} >= {
        "socket",
        "hil.daemon",
        "drivers.bus",
        "hil.mcapio.sink",
    }
    assert not is_under("hil.daemonic", "hil.daemon") and not is_under("cantools", "can")


PROJECT = ("hil", "drivers", "plant_emulator")


def _path_of(module: str) -> Path | None:
    p = ROOT / Path(*module.split("."))
    return next((c for c in (p.with_suffix(".py"), p / "__init__.py") if c.is_file()), None)


def closure(module: str) -> dict[str, Path]:
    """The project's modules that importing ``module`` runs (its parents' __init__ too)."""
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        mod = todo.pop()
        parts = mod.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b, a.b.c
            name = ".".join(parts[:i])
            path = _path_of(name)
            if name in seen or path is None:
                continue
            seen[name] = path
            todo += [m for _, m, _ in imports(path) if m.split(".")[0] in PROJECT]
    return seen


def test_the_supervisor_pulls_in_no_io_through_what_it_imports() -> None:
    """cycle-sans-io for everything importing hil.daemon.cycle runs, not its own lines only."""
    contract = next(c for c in CONTRACTS if c.name == "cycle-sans-io")
    mods = closure("hil.daemon.cycle")
    assert "hil.control.base" in mods and "drivers.encoder" in mods  # it did follow imports
    bad = [v for path in mods.values() for v in violations(contract, path)]
    assert not bad, "importing hil.daemon.cycle runs I/O modules:\n  " + "\n  ".join(bad)
