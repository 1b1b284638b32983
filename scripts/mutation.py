"""Mutation testing of the numeric and protocol core with mutmut, module by module (`make mutation`).

Each group (a set of source files and the test files that guard them) runs on its own fresh copy
of the tree in a scratch folder outside the checkout, so neither the source files nor the
checkout's mutmut state are ever touched: mutmut writes its mutants and its state under the
copy's `mutants/` folder. Its configuration is written into the copy's `setup.cfg` (the
checkout's pyproject.toml has no `[tool.mutmut]` table, so mutmut reads setup.cfg).

One worker (`--max-children 1`): the machine has two shared cores. The table (one row per
source file) goes to stdout and to `.mutation/report.md`; every surviving mutant's diff goes
to `.mutation/survivors.md`, for docs/testing.md to explain or a test to kill.

    python scripts/mutation.py                # every group
    python scripts/mutation.py protocol cycle # some groups
    python scripts/mutation.py --list
    python scripts/mutation.py control --mutants 'hil.control.base.*' 'hil.control.fopi.*'

`--mutants` (mutmut 3 takes fnmatch globs of mutant names) runs and reports only the matching
mutants of a group: one file or function re-scored without the whole group's run.
`--sample N` runs every N-th mutant instead of the group's own sample (`--sample 1`: all).

`--recheck GROUP` runs no mutmut: the latest run's survivors, on that run's own mutants in its
scratch copy, against the group's tests/test_mutants_*.py new or changed since (mutmut's
trampoline, one child forked per mutant). A new test file would change mutmut's test
selection, which resets every verdict of the group; this keeps the run's verdicts and moves
the survivors the new tests kill to killed (listed in `.mutation/GROUP.json`, "rechecked").
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import fnmatch
import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Group:
    name: str
    sources: tuple[str, ...]  # mutated files (globs relative to the root)
    tests: tuple[str, ...]  # test files (globs relative to the root)
    deselect: tuple[str, ...] = ()  # test ids left out of the mutation run (docs/testing.md)
    sample: int = 1  # run every sample-th mutant (sorted by name) only (docs/testing.md)


# Each module against its own tests (and the tests/test_mutants_*.py added for its survivors).
GROUPS = (
    Group(
        "protocol",
        ("drivers/protocol.py", "drivers/codec.py", "drivers/dbc_layout.py"),
        (
            "tests/test_drivers_protocol.py",
            "tests/test_mutants_protocol*.py",
            "tests/test_codec.py",
        ),
    ),
    Group(
        "cycle",
        ("hil/daemon/cycle.py",),
        (
            "tests/test_supervisor.py",
            "tests/test_supervisor_states.py",
            "tests/test_arm_latched_heartbeat.py",
            "tests/test_mutants_cycle.py",
        ),
    ),
    Group(
        "control",
        ("hil/control/*.py",),
        ("tests/test_control_*.py", "tests/test_mutants_control*.py"),
        # the L = 10 000 half of a memory-length sweep: 6 s of the 23-28 s every surviving
        # mutant of the constant-cost operator would run; L = 1000 runs the same code
        tuple(
            f"tests/test_control_fractional.py::test_constant_cost_error_against_gl_same_memory"
            f"[10000-{a}]"
            for a in ("0.2", "0.5", "0.8", "-0.95")
        ),
    ),
    Group(
        "plant",
        (
            "plant_emulator/models.py",
            "plant_emulator/integrate.py",
            "plant_emulator/fixed_order.py",
        ),
        ("tests/test_plant_*.py", "tests/test_mutants_plant*.py"),
        # the same open-loop run in subprocesses under every BLAS kernel, compared with
        # itself: a mutant changes every variant alike, so it only fails where a faster test
        # fails too (1.2 s of the 7.5 s every surviving mutant would run)
        ("tests/test_plant_portable.py::test_open_loop_plant_equal_under_every_kernel",),
        # 1840 mutants whose survivors each run ~6 s of plant tests: about 45 min in all
        # here, so a fixed sample of every 6th mutant (by name) is run
        sample=6,
    ),
)

# The packages the tests import (copied whole into mutants/, only the sources above mutated),
# and the other files tests read from the tree.
PACKAGES = ("hil", "drivers", "plant_emulator")
ALSO_COPY = ("configs", "docs", "bench", "README.md")
EXCLUDE = {
    ".venv",
    ".git",
    "mutants",
    ".mutation",
    "logs",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    "__pycache__",
    ".vcan-reports",
    "build",
    "dist",
}

# mutmut's statuses, folded into the table's columns.
KILLED = {"killed", "caught by type check"}
TIMEOUT = {"timeout"}
SURVIVED = {"survived"}
UNCOVERED = {"no tests"}


def copy_tree(dest: Path) -> None:
    """The checkout at ``dest`` without its venv, git, caches and logs (also scripts/probes.py)."""
    if dest.exists():
        shutil.rmtree(dest)

    def ignore(folder: str, names: list[str]) -> set[str]:
        return {n for n in names if n in EXCLUDE or n.endswith(".egg-info")}

    shutil.copytree(ROOT, dest, ignore=ignore, symlinks=True)


def _expand(patterns: tuple[str, ...]) -> list[str]:
    out: list[str] = []
    for pattern in patterns:
        out += sorted(str(p.relative_to(ROOT)) for p in ROOT.glob(pattern))
    return out


def _setup_cfg(group: Group, tests: list[str]) -> str:
    def lines(items) -> str:
        return "".join(f"\n    {x}" for x in items)

    return (
        "[mutmut]\n"
        f"source_paths ={lines(PACKAGES)}\n"
        f"only_mutate ={lines(group.sources)}\n"
        f"pytest_add_cli_args_test_selection ={lines(tests)}\n"
        "pytest_add_cli_args =\n    -p\n    no:cacheprovider\n    -q"
        + "".join(f"\n    --deselect\n    {t}" for t in group.deselect)
        + "\n"
        f"also_copy ={lines(ALSO_COPY)}\n"
        "use_git_change_detection = false\n"
    )


def _mutmut(work: Path, *args: str, log=None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "mutmut"
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", HYPOTHESIS_PROFILE="default")
    return subprocess.run(
        [str(exe), *args],
        cwd=work,
        env=env,
        text=True,
        stdout=log or subprocess.PIPE,
        stderr=subprocess.STDOUT,
        check=False,
    )


_RESULT = re.compile(r"^\s+(\S+): (.+)$")


def _statuses(work: Path) -> dict[str, str]:
    res = _mutmut(work, "results", "--all", "true")
    out = {}
    for line in res.stdout.splitlines():
        m = _RESULT.match(line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


_SEP = "\x1e"
_SHOW = """
import sys
from mutmut.mutation.diff_apply import find_mutant
from mutmut.mutation.diff_apply import get_diff_for_mutant
for name in sys.stdin.read().split():
    print(name, get_diff_for_mutant(name, path=find_mutant(name).path), sep="\\n", end="%s")
"""


def _diffs(work: Path, mutants: list[str]) -> dict[str, str]:
    """Every mutant's diff, from one process (`mutmut show` per mutant costs a second each)."""
    if not mutants:
        return {}
    res = subprocess.run(
        [sys.executable, "-c", _SHOW % _SEP],
        cwd=work,
        input=" ".join(mutants),
        text=True,
        capture_output=True,
        check=False,
    )
    out = {}
    for chunk in res.stdout.split(_SEP):
        name, _, diff = chunk.strip("\n").partition("\n")
        if name:
            out[name] = diff
    return out


def _module_of(mutant: str) -> str:
    # "drivers.protocol.x_encode__mutmut_3" or "hil.control.base.xǁPidǁstep__mutmut_1"
    head = mutant.split("__mutmut_")[0]
    parts = head.split(".")
    while parts and (parts[-1].startswith("x_") or parts[-1].startswith("xǁ")):
        parts.pop()
    return ".".join(parts)


def _selected(names, globs: tuple[str, ...]) -> list[str]:
    """The mutant names matching any glob (all of them without globs), sorted."""
    return sorted(n for n in names if not globs or any(fnmatch.fnmatch(n, g) for g in globs))


def run_group(
    group: Group,
    scratch: Path,
    outdir: Path,
    resume: bool = False,
    unchecked: bool = False,
    globs: tuple[str, ...] = (),
) -> tuple[list[dict], list[tuple]]:
    work = scratch / group.name
    tests = _expand(group.tests)
    cfg = _setup_cfg(group, tests)
    if resume and (work / "mutants").is_dir() and (work / "setup.cfg").read_text() == cfg:
        # mutmut's own incremental run: the same mutants and test selection, the group's
        # tests/test_mutants_*.py copied in anew (the other tests as they were); mutmut
        # re-runs the verdicts an edited test can change
        for t in tests:
            if t.startswith("tests/test_mutants_"):
                shutil.copy2(ROOT / t, work / t)
    else:
        copy_tree(work)
        (work / "setup.cfg").write_text(cfg)
    log_path = outdir / f"{group.name}.log"
    t0 = time.monotonic()
    names: list[str] = []
    rerun: list[str] = []
    if resume and unchecked and (work / "mutants").is_dir():
        # an interrupted run: only the mutants it left unchecked
        rerun = [m for m, st in _statuses(work).items() if st == "not checked"]
        if group.sample > 1 or globs:
            keep = set(_selected(_statuses(work), globs)[:: group.sample])
            rerun = [m for m in rerun if m in keep]
        rerun = rerun or ["no.such.mutant"]
    elif group.sample > 1 or globs:
        # generate the mutants (and the stats) without running any, then run every n-th
        # (of the ones the globs select)
        with open(log_path, "w") as log:
            _mutmut(work, "run", "--max-children", "1", "no.such.mutant", log=log)
        names = _selected(_statuses(work), globs)[:: group.sample]
    with open(log_path, "a") as log:
        res = _mutmut(work, "run", "--max-children", "1", *(rerun or names), log=log)
    seconds = time.monotonic() - t0
    if res.returncode != 0:
        print(f"[{group.name}] mutmut run exited {res.returncode}; see {log_path}", file=sys.stderr)
    statuses = _statuses(work)
    if group.sample > 1 or globs:
        keep = set(_selected(statuses, globs)[:: group.sample])
        statuses = {m: st for m, st in statuses.items() if m in keep}
    by_module: dict[str, Counter] = {}
    survivors = []
    for mutant, status in sorted(statuses.items()):
        mod = _module_of(mutant)
        by_module.setdefault(mod, Counter())[status] += 1
        if status not in KILLED | TIMEOUT:
            survivors.append((mod, mutant, status))
    # a diff for each mutant with a verdict (one not checked has none to explain yet)
    diffs = _diffs(work, [m for _, m, st in survivors if st in SURVIVED | UNCOVERED])
    survivors = [(mod, m, st, diffs.get(m, "")) for mod, m, st in survivors]
    rows = []
    for mod, c in sorted(by_module.items()):
        total = sum(c.values())
        killed = sum(c[s] for s in KILLED)
        timeout = sum(c[s] for s in TIMEOUT)
        uncovered = sum(c[s] for s in UNCOVERED)
        other = total - killed - timeout - uncovered - sum(c[s] for s in SURVIVED)
        rows.append(
            dict(
                group=group.name,
                module=mod,
                mutants=total,
                killed=killed,
                survived=total - killed - timeout,
                timeout=timeout,
                uncovered=uncovered,
                other=other,
                score=(killed + timeout) / total if total else float("nan"),
                seconds=seconds / max(1, len(by_module)),
            )
        )
    print(f"[{group.name}] {len(statuses)} mutants in {seconds:.0f} s", flush=True)
    return rows, survivors


def _machine() -> str:
    load = os.getloadavg()
    return (
        f"{os.cpu_count()} cores, kernel {platform.release()}, Python "
        f"{platform.python_version()}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )


def _table(rows: list[dict]) -> str:
    head = (
        "| module | mutants | killed | survived | timeout | score | (survived: no test ran) |\n"
        "|---|---:|---:|---:|---:|---:|---:|\n"
    )
    body = "".join(
        f"| {r['module']} | {r['mutants']} | {r['killed']} | {r['survived']} | {r['timeout']} "
        f"| {100 * r['score']:.1f} % | {r['uncovered']} |\n"
        for r in rows
    )
    tot = {
        k: sum(r[k] for r in rows)
        for k in ("mutants", "killed", "survived", "timeout", "uncovered")
    }
    score = (tot["killed"] + tot["timeout"]) / tot["mutants"] if tot["mutants"] else float("nan")
    body += (
        f"| **all** | {tot['mutants']} | {tot['killed']} | {tot['survived']} | "
        f"{tot['timeout']} | {100 * score:.1f} % | {tot['uncovered']} |\n"
    )
    return head + body


def _merge(earlier: dict, part: dict) -> dict:
    """A --mutants run's modules replace theirs in the group's earlier result; the rest stay."""
    mods = {r["module"] for r in part["rows"]}
    rows = [r for r in earlier["rows"] if r["module"] not in mods] + part["rows"]
    survivors = [s for s in earlier["survivors"] if s[0] not in mods] + part["survivors"]
    return dict(
        part,
        rows=sorted(rows, key=lambda r: r["module"]),
        survivors=sorted(survivors, key=lambda s: (s[0], s[1])),
        seconds=earlier.get("seconds", 0) + part["seconds"],
        parts=earlier.get("parts", [earlier.get("mutants") or ["*"]]) + [part["mutants"]],
    )


RECHECKED = "killed by a test added after the run"


_RECHECK = """
import os, signal, sys, pytest
from mutmut.mutation.trampoline import set_mutant_under_test
tests = sys.argv[1:]
args = ["-q", "-x", "-p", "no:cacheprovider", *tests]
pytest.main(["--collect-only", *args])  # imports once; each mutant forks from here
for name in [""] + sys.stdin.read().split():
    pid = os.fork()
    if pid == 0:
        set_mutant_under_test(name)
        signal.alarm(600)  # a mutant that loops: killed by the alarm, a timeout
        sys.stdout = sys.stderr = open(os.devnull, "w")
        os._exit(int(pytest.main(args)))
    _, status = os.waitpid(pid, 0)
    print(name or "-", os.waitstatus_to_exitcode(status), file=sys.__stderr__, flush=True)
"""


def _killed_by(mutants_dir: Path, mutants: list[str], tests: list[str]) -> list[str]:
    """The mutants for which ``tests`` fail: mutmut's own trampoline in the run's mutants/
    folder, each mutant in a child forked after the imports (as mutmut runs them).
    Refuses if the tests fail with no mutant."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    res = subprocess.run(
        [sys.executable, "-c", _RECHECK, *tests],
        cwd=mutants_dir,
        env=env,
        input=" ".join(mutants),
        text=True,
        capture_output=True,
        check=False,
    )
    codes = dict(line.rsplit(" ", 1) for line in res.stderr.splitlines() if line.count(" ") == 1)
    if codes.get("-") != "0":
        raise SystemExit(f"the tests fail without a mutant: {' '.join(tests)}\n{res.stderr}")
    # 5: no test collected (a wrong selection, not a kill)
    return [m for m in mutants if codes.get(m, "0") not in ("0", "5")]


def recheck_group(group: Group, scratch: Path, run: dict, globs: tuple[str, ...] = ()) -> dict:
    """The run's survivors (those matching ``globs``, all without) against the group's
    tests/test_mutants_*.py that are new or changed since the run copied the tree (the
    others ran in it), on the run's own mutants: no new mutmut run, as a new test file
    changes mutmut's test selection, which makes it reset every verdict. Kills move from
    survived to killed, named in the result's ``rechecked``; each verdict is kept in the
    scratch copy's recheck.json for these test files' contents, so a later recheck (of the
    same run resumed, say) does not redo it."""
    work = scratch / group.name
    if not (work / "mutants").is_dir():
        raise SystemExit(f"[{group.name}] no run to recheck in {work}")
    tests = [
        t
        for t in _expand(group.tests)
        if t.startswith("tests/test_mutants_")
        and (not (work / t).is_file() or (work / t).read_bytes() != (ROOT / t).read_bytes())
    ]
    if not tests:
        raise SystemExit(f"[{group.name}] no new or changed tests/test_mutants_*.py to recheck")
    for t in tests:
        shutil.copy2(ROOT / t, work / "mutants" / t)
    key = " ".join(f"{t}:{hashlib.sha256((ROOT / t).read_bytes()).hexdigest()[:16]}" for t in tests)
    cache_path = work / "recheck.json"
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    done = cache.setdefault(key, {})  # mutant -> killed
    wanted = [
        m
        for _mod, m, st, _d in run["survivors"]
        if st in SURVIVED | UNCOVERED and (not globs or any(fnmatch.fnmatch(m, g) for g in globs))
    ]
    todo = [m for m in wanted if m not in done]
    for m in todo:
        done[m] = False
    for m in _killed_by(work / "mutants", todo, tests):
        done[m] = True
    cache_path.write_text(json.dumps(cache, indent=1))
    gone = {m for m in wanted if done[m]}
    by_mod = Counter(_module_of(m) for m in gone)
    rows = [
        dict(
            r,
            killed=r["killed"] + by_mod[r["module"]],
            survived=r["survived"] - by_mod[r["module"]],
            score=(r["killed"] + r["timeout"] + by_mod[r["module"]]) / r["mutants"],
        )
        for r in run["rows"]
    ]
    print(f"[{group.name}] recheck: {len(gone)} of {len(wanted)} survivors killed")
    return dict(
        run,
        rows=rows,
        survivors=[s for s in run["survivors"] if s[1] not in gone],
        rechecked=sorted(set(run.get("rechecked", [])) | gone),
        recheck_tests=tests,
        recheck_finished=dt.datetime.now().strftime("%Y-%m-%d %H:%M"),
        recheck_machine=_machine(),
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("groups", nargs="*", help="groups to run (default: all)")
    p.add_argument("--list", action="store_true", help="list the groups and exit")
    p.add_argument(
        "--scratch",
        type=Path,
        default=Path(tempfile.gettempdir()) / "hil-mutation",
        help="where the copies of the tree go (default: %(default)s)",
    )
    p.add_argument(
        "--out", type=Path, default=ROOT / ".mutation", help="report folder (default: .mutation/)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="reuse a group's scratch copy (same test file list) with its "
        "tests/test_mutants_*.py taken anew: mutmut re-runs only the mutants they can change",
    )
    p.add_argument(
        "--unchecked",
        action="store_true",
        help="with --resume: run only the mutants an interrupted run left unchecked",
    )
    p.add_argument(
        "--recheck",
        action="store_true",
        help="no mutmut run: the latest run's survivors (.mutation/GROUP.json, its scratch "
        "copy) against the group's tests/test_mutants_*.py as they are now",
    )
    p.add_argument(
        "--sample",
        type=int,
        default=None,
        metavar="N",
        help="run every N-th mutant (by name) instead of the group's own sample (1: all)",
    )
    p.add_argument(
        "--mutants",
        nargs="+",
        default=(),
        metavar="GLOB",
        help="run and report only the mutants whose names match these fnmatch globs "
        "(e.g. 'hil.control.base.*'); with one group only",
    )
    return p


def _write_report(out: Path, chosen: list[Group], total: float) -> str:
    """report.md and survivors.md from every group's latest result in ``out``."""
    runs = [
        json.loads((out / f"{g.name}.json").read_text())
        for g in GROUPS
        if (out / f"{g.name}.json").is_file()
    ]
    table = _table([r for run in runs for r in run["rows"]])
    lines = "".join(
        f"- {run['group']}: finished {run['finished']}, {run['seconds'] / 60:.1f} min; "
        f"{run['machine']}"
        + (
            f"; rechecked {run['recheck_finished']}: {len(run['rechecked'])} survivors "
            f"killed by {', '.join(run['recheck_tests'])}"
            if run.get("rechecked")
            else ""
        )
        + "\n"
        for run in runs
    )
    report = (
        f"# Mutation score (mutmut)\n\nThis run: {', '.join(g.name for g in chosen)}, "
        f"{total / 60:.1f} min. Groups:\n\n{lines}\n{table}"
    )
    (out / "report.md").write_text(report)
    with open(out / "survivors.md", "w") as f:
        f.write("# Surviving mutants (every group's latest run)\n\n")
        for run in runs:
            for _mod, mutant, status, diff in run["survivors"]:
                f.write(f"## {mutant} ({status})\n\n```diff\n{diff.strip()}\n```\n\n")
    return report


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    a = p.parse_args(argv)
    if a.list:
        for g in GROUPS:
            print(f"{g.name}: {' '.join(_expand(g.sources))} <- {' '.join(_expand(g.tests))}")
        return 0
    chosen = [g for g in GROUPS if not a.groups or g.name in a.groups]
    if a.sample is not None:
        if a.sample < 1:
            p.error("--sample must be >= 1")
        chosen = [dataclasses.replace(g, sample=a.sample) for g in chosen]
    unknown = set(a.groups) - {g.name for g in GROUPS}
    if unknown:
        p.error(f"unknown group(s): {', '.join(sorted(unknown))}")
    if a.mutants and len(chosen) != 1:
        p.error("--mutants needs exactly one group")
    scratch = a.scratch.resolve()
    if scratch == ROOT or ROOT in scratch.parents:
        p.error("--scratch must be outside the checkout")
    a.out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    for g in chosen:
        t0 = time.monotonic()
        if a.recheck:
            path = a.out / f"{g.name}.json"
            if not path.is_file():
                p.error(f"--recheck: no earlier run of {g.name} in {a.out}")
            run = recheck_group(g, scratch, json.loads(path.read_text()), tuple(a.mutants))
            path.write_text(json.dumps(run, indent=1))
            continue
        rows, survivors = run_group(g, scratch, a.out, a.resume, a.unchecked, tuple(a.mutants))
        run = {
            "group": g.name,
            "mutants": list(a.mutants),
            "finished": dt.datetime.now().strftime("%Y-%m-%d %H:%M"),
            "seconds": round(time.monotonic() - t0),
            "machine": _machine(),
            "rows": rows,
            "survivors": [list(x) for x in survivors],
        }
        path = a.out / f"{g.name}.json"
        if a.mutants and path.is_file():
            run = _merge(json.loads(path.read_text()), run)
        path.write_text(json.dumps(run, indent=1))
    report = _write_report(a.out, chosen, time.monotonic() - started)
    print()
    print(report)
    print(f"survivors' diffs: {a.out / 'survivors.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
