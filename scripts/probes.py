"""Issue 16's probe mutations, each reapplied to the current code: does the host suite fail?

Each probe is one deliberate bug (one or two textual replacements, each of which must occur
exactly once in its file, so a probe that no longer matches the code is reported as stale
rather than silently skipped). For each, the tree is copied to a scratch folder outside the
checkout, the bug applied there, and pytest run in the copy with ``PYTHONPATH`` pointing at
it (the editable install's finder comes after ``sys.path``, so the copy's packages are the
ones imported; checked before each run). The probe's own test files run first with ``-x``:
they are part of the host suite, so a failure there is a failure of the host suite. Only if
they pass is the whole host suite run (``tests --ignore=tests/vcan -x``).

    python scripts/probes.py               # every probe
    python scripts/probes.py --baseline    # the unmutated copy passes every probe's tests
    python scripts/probes.py --list
    python scripts/probes.py gain_half heartbeat

Exit 0 when every probe made the suite fail (and, with --baseline, the baseline passed).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from mutation import copy_tree  # scripts/ is on the path: one copy rule for both

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Probe:
    name: str
    rule: str  # what the bug breaks, in the words
    edits: tuple[tuple[str, str, str], ...]  # (file, text, replacement), each text unique
    tests: tuple[str, ...]  # the probe's own tests, run first


PROBES = (
    Probe(
        "gain_half",
        "back-calculation tracking gain 0.5/T instead of 1/T",
        (("hil/control/base.py", "kt = 1.0 / self.period", "kt = 0.5 / self.period"),),
        ("tests/test_control_antiwindup.py", "tests/test_control_laws.py"),
    ),
    Probe(
        "gain_tenth",
        "back-calculation tracking gain 0.1/T instead of 1/T",
        (("hil/control/base.py", "kt = 1.0 / self.period", "kt = 0.1 / self.period"),),
        ("tests/test_control_antiwindup.py", "tests/test_control_laws.py"),
    ),
    Probe(
        "fopi_gain_half",
        "non-split FO-PI tracking gain 0.5/d0 instead of 1/d0",
        (
            (
                "hil/control/fopi.py",
                "self._kt = 1.0 / self.op.feedthrough",
                "self._kt = 0.5 / self.op.feedthrough",
            ),
        ),
        ("tests/test_control_antiwindup.py", "tests/test_control_laws.py"),
    ),
    Probe(
        "bumpless_d_sign",
        "the D term's sign flipped in the bumpless initialise",
        (
            (
                "hil/control/base.py",
                "self.integral = u - (self.kp * (e if self.p_on_error else -y) + self.kd * d)",
                "self.integral = u - (self.kp * (e if self.p_on_error else -y) - self.kd * d)",
            ),
        ),
        ("tests/test_control_bumpless.py",),
    ),
    Probe(
        "servo_backlash_doubled",
        "the modular servo's backlash doubled",
        (
            (
                "plant_emulator/models.py",
                "                math.radians(p.backlash_deg),\n            ),\n        ),\n"
                '        description="modular servo: motor -(backlash)- load"',
                "                2 * math.radians(p.backlash_deg),\n            ),\n        ),\n"
                '        description="modular servo: motor -(backlash)- load"',
            ),
        ),
        ("tests/test_plant_backlash_gap.py",),
    ),
    Probe(
        "drive_bit_dropped",
        "the drive's saturation bit not passed to the controller",
        (
            (
                "hil/daemon/cycle.py",
                "ctrl.step(setpoint, held_speed, drive_saturated=held_sat)",
                "ctrl.step(setpoint, held_speed, drive_saturated=False)",
            ),
            (
                "hil/daemon/cycle.py",
                "u = ctrl.step(setpoint, out.speed_rad_s, drive_saturated=out.drive_saturated)",
                "u = ctrl.step(setpoint, out.speed_rad_s, drive_saturated=False)",
            ),
        ),
        ("tests/test_supervisor.py", "tests/test_mutants_cycle.py"),
    ),
    Probe(
        "skipped_not_stepped",
        "the controller not stepped once per skipped deadline",
        (("hil/daemon/cycle.py", "for _ in range(skipped):", "for _ in range(0):"),),
        ("tests/test_supervisor.py", "tests/test_mutants_cycle.py"),
    ),
    Probe(
        "skipped_not_counted",
        "skipped deadlines not counted toward the FAULT limit",
        (("hil/daemon/cycle.py", "self._missed_row += skipped\n", "pass\n"),),
        ("tests/test_supervisor.py", "tests/test_mutants_cycle.py"),
    ),
    Probe(
        "no_mode0_on_exception",
        "no mode-0 COMMAND when an exception ends the run",
        (
            (
                "hil/daemon/loop.py",
                "            self._safe_stop()\n            raise\n",
                "            self._stopped = True\n            raise\n",
            ),
        ),
        ("tests/test_stop_paths.py", "tests/test_loop.py"),
    ),
    Probe(
        "no_fault_after_resets",
        "no FAULT after 3 failed reset edges",
        (
            (
                "hil/daemon/cycle.py",
                "if self._reset_tries >= RESET_ATTEMPTS and not reset:",
                "if False:",
            ),
        ),
        ("tests/test_supervisor.py", "tests/test_supervisor_states.py"),
    ),
    Probe(
        "heartbeat_never_sent",
        "DAEMON_HEARTBEAT never sent",
        (
            (
                "hil/daemon/loop.py",
                "        self.rig.heartbeat(str(self.state))\n",
                "        pass\n",
            ),
        ),
        ("tests/test_loop.py", "tests/test_sim.py"),
    ),
    Probe(
        "flush_interval_doubled",
        "the MCAP flush interval doubled",
        (
            (
                "hil/mcapio/filewriter.py",
                "self.flush_interval_s = flush_interval_s",
                "self.flush_interval_s = 2 * flush_interval_s",
            ),
        ),
        ("tests/test_mcaplog.py", "tests/test_log_hostile.py"),
    ),
)

HOST_SUITE = ("tests", "--ignore=tests/vcan", "-x")


def apply(probe: Probe, tree: Path) -> None:
    """The probe's edits in ``tree``; ValueError naming the edit that no longer matches."""
    for rel, old, new in probe.edits:
        path = tree / rel
        text = path.read_text()
        n = text.count(old)
        if n != 1:
            raise ValueError(f"{probe.name}: {rel} has {n} copies of {old!r} (needs exactly 1)")
        path.write_text(text.replace(old, new))


def _pytest(tree: Path, args: tuple[str, ...], log: Path) -> int:
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args]
    with open(log, "w") as f:
        return subprocess.run(cmd, cwd=tree, env=env, stdout=f, stderr=subprocess.STDOUT).returncode


def _imports_copy(tree: Path) -> bool:
    code = "import hil, drivers, plant_emulator; print(hil.__file__, plant_emulator.__file__)"
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True
    ).stdout
    return all(Path(p).resolve().is_relative_to(tree.resolve()) for p in out.split())


def run_probe(probe: Probe, scratch: Path) -> tuple[str, str, float]:
    """(verdict, where, seconds): caught by its own tests, by the host suite, or not."""
    tree = scratch / probe.name
    t0 = time.monotonic()
    copy_tree(tree)
    apply(probe, tree)
    if not _imports_copy(tree):
        raise RuntimeError(f"{probe.name}: the copy's packages are not the ones imported")
    log = scratch / f"{probe.name}.log"
    if _pytest(tree, (*probe.tests, "-x"), log) != 0:
        return "caught", " ".join(probe.tests), time.monotonic() - t0
    if _pytest(tree, HOST_SUITE, log) != 0:
        return "caught", "host suite", time.monotonic() - t0
    return "NOT CAUGHT", "host suite", time.monotonic() - t0


def baseline(scratch: Path) -> int:
    """The unmutated copy passes every probe's own tests (so a failure above is the probe's)."""
    tree = scratch / "baseline"
    copy_tree(tree)
    tests = sorted({t for p in PROBES for t in p.tests})
    rc = _pytest(tree, tuple(tests), scratch / "baseline.log")
    print(f"baseline ({len(tests)} files): {'pass' if rc == 0 else f'FAIL (pytest exit {rc})'}")
    return rc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("probes", nargs="*", help="probes to run (default: all)")
    p.add_argument("--list", action="store_true", help="list the probes and exit")
    p.add_argument("--baseline", action="store_true", help="first run the unmutated copy")
    p.add_argument(
        "--scratch",
        type=Path,
        default=Path(tempfile.gettempdir()) / "hil-probes",
        help="where the copies go (default: %(default)s)",
    )
    a = p.parse_args(argv)
    if a.list:
        for pr in PROBES:
            print(f"{pr.name}: {pr.rule}")
        return 0
    names = {pr.name for pr in PROBES}
    unknown = sorted(set(a.probes) - names)
    if unknown:
        p.error(f"unknown probe(s): {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    scratch = a.scratch.resolve()
    if scratch == ROOT or ROOT in scratch.parents:
        p.error("--scratch must be outside the checkout")
    scratch.mkdir(parents=True, exist_ok=True)
    bad = baseline(scratch) if a.baseline else 0
    for pr in PROBES:
        if a.probes and pr.name not in a.probes:
            continue
        try:
            verdict, where, s = run_probe(pr, scratch)
        except ValueError as exc:
            verdict, where, s = "STALE", str(exc), 0.0
        bad += verdict != "caught"
        print(f"{pr.name:24s} {verdict:10s} {s:6.0f} s  {pr.rule}  [{where}]", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
