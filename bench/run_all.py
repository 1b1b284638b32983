"""Run every ``bench/bench_*.py`` (``make bench``); each prints its own table, and a full run
rewrites the generated part of docs/benchmarks.md from what the benches reported.

Each benchmark reports through :func:`bench.harness.report`; this runner wraps it to keep
every table a benchmark reports (and what it printed, for one that prints its own), then
writes them, with the date, the machine, the load average and each benchmark's run time,
between the two markers of docs/benchmarks.md. Everything outside the markers (the
hand-written sections: method, targets, the mutation score) is left as it is.

``python -m bench.run_all [NAME ...]`` runs some (``writer`` or ``bench_writer``); a run
of some rewrites the file only with ``--write`` (the other benchmarks' tables would go).
``--budget-s S`` (default 900, the 15 minutes ``make bench`` must fit in) is checked at
the end: over it, the generated part and the last line say so, with the CPU time, which
tells a slow benchmark from a loaded machine (the exit status is 1 only when a benchmark
failed). To fit, the slowest
benchmark, bench_report (a 10-minute log read whole, each round two passes of 20-100 s),
runs 2 rounds here (``HIL_BENCH_ROUNDS``, its own knob; 3 when run alone) unless the
variable is set.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench import harness

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "benchmarks.md"
BEGIN = "<!-- make bench: generated from here (bench/run_all.py); edits inside are lost -->"
END = "<!-- make bench: generated to here -->"
BUDGET_S = 900.0
PRINTED_LINES = 40  # of a benchmark that prints its own table: its last lines


@dataclass
class BenchRun:
    """One benchmark's outcome: its reported tables, its printed text, its run time."""

    name: str
    seconds: float = 0.0
    cpu_s: float = 0.0  # its process's and its children's user + system time
    tables: list[tuple[str, list[harness.Comparison]]] = field(default_factory=list)
    printed: str = ""
    error: str = ""


class _Tee(io.TextIOBase):
    """Writes to the terminal and keeps a copy."""

    def __init__(self, out) -> None:
        self.out = out
        self.kept = io.StringIO()

    def write(self, s: str) -> int:
        self.kept.write(s)
        return self.out.write(s)

    def flush(self) -> None:
        self.out.flush()


def _cpu_s() -> float:
    """User + system time of this process and its waited-for children."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _run_one(name: str) -> BenchRun:
    run = BenchRun(name)
    original = harness.report

    def keep(suite: str, comparisons: list, save: bool = True) -> str:
        run.tables.append((suite, list(comparisons)))
        return original(suite, comparisons, save)

    harness.report = keep  # the benchmarks import it from the module when imported here
    tee = _Tee(sys.stdout)
    t0, c0 = time.monotonic(), _cpu_s()
    print(f"\n### {name}", flush=True)
    try:
        with contextlib.redirect_stdout(tee):
            module = importlib.import_module(f"bench.{name}")
            module.report = keep  # a module imported before (a re-run) keeps the old binding
            module.main()
    except Exception as exc:  # one broken benchmark must not hide the others
        run.error = f"{type(exc).__name__}: {exc}"
        print(f"{name} FAILED: {run.error}", flush=True)
    finally:
        harness.report = original
    run.seconds, run.cpu_s = time.monotonic() - t0, _cpu_s() - c0
    run.printed = tee.kept.getvalue()
    print(f"### {name}: {run.seconds:.1f} s ({run.cpu_s:.1f} CPU-s)", flush=True)
    return run


def _cell(x: float) -> str:
    return f"{x:,.2f}" if abs(x) < 1e4 else f"{x:,.0f}"


def _table(suite: str, comparisons: list[harness.Comparison]) -> list[str]:
    lines = [
        f"`{suite}`: times per call in µs unless a row says otherwise; ratio = case median / "
        "baseline median",
        "",
        "| case / baseline | n | min | median | p99 | max | ratio |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for c in comparisons:
        for s, ratio in ((c.case, f"{c.ratio:.3f}"), (c.baseline, "base")):
            name = s.name.replace("|", "\\|")
            lines.append(
                f"| {name} | {s.n} | {_cell(s.min_us)} | {_cell(s.median_us)} | "
                f"{_cell(s.p99_us)} | {_cell(s.max_us)} | {ratio} |"
            )
        for k, v in c.extra.items():
            text = f"{k}: {v}" if str(v) != "" else k
            lines.append(f"| &nbsp;&nbsp;{text.replace('|', '/')} | | | | | | |")
    return lines


def render(runs: list[BenchRun], total_s: float, load0: tuple, budget_s: float) -> str:
    """The generated part of docs/benchmarks.md (markers included)."""
    load1 = os.getloadavg()
    over = total_s > budget_s
    cpu_s = sum(r.cpu_s for r in runs)
    lines = [
        BEGIN,
        "## All benchmarks, as `make bench` last measured them",
        "",
        f"Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
        f"{harness.format_machine()}. Load average (1, 5, 15 min) at the start "
        f"{' '.join(f'{x:.2f}' for x in load0)}, at the end {' '.join(f'{x:.2f}' for x in load1)}"
        f" (2 cores shared with other sessions: quote medians and ratios, not p99). "
        f"`make bench` took {total_s / 60:.1f} min ({cpu_s / 60:.1f} CPU-min)"
        + (f", OVER its {budget_s / 60:.0f}-minute budget." if over else ".")
        + " Each table below is the benchmark's own report, as printed.",
        "",
    ]
    for run in runs:
        lines += [f"### {run.name} ({run.seconds:.0f} s, {run.cpu_s:.0f} CPU-s)", ""]
        if run.error:
            lines += [f"FAILED: {run.error}", ""]
        for suite, comps in run.tables:
            lines += [*_table(suite, comps), ""]
        if not run.tables and run.printed.strip():
            tail = run.printed.strip().splitlines()[-PRINTED_LINES:]
            lines += ["```", *tail, "```", ""]
    lines.append(END)
    return "\n".join(lines)


def rewrite(doc: Path, block: str) -> None:
    """Put ``block`` between the markers of ``doc`` (after its first section if it has none)."""
    text = doc.read_text(encoding="utf-8")
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        new = head + block + tail
    else:
        cut = text.find("\n## ")
        cut = len(text) if cut < 0 else cut + 1
        new = text[:cut] + block + "\n\n" + text[cut:]
    doc.write_text(new, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    write = "--write" in args
    budget_s = BUDGET_S
    if "--budget-s" in args:
        i = args.index("--budget-s")
        budget_s = float(args[i + 1])
        del args[i : i + 2]
    only = {a for a in args if not a.startswith("--")}
    here = Path(__file__).resolve().parent
    names = sorted(p.stem for p in here.glob("bench_*.py"))
    chosen = [n for n in names if not only or n in only or n.removeprefix("bench_") in only]
    os.environ.setdefault("HIL_BENCH_ROUNDS", "2")  # bench_report's rounds (see above)
    load0 = os.getloadavg()
    t0 = time.monotonic()
    runs = [_run_one(name) for name in chosen]
    total_s = time.monotonic() - t0
    print(f"\nmake bench: {len(runs)} benchmarks in {total_s / 60:.1f} min", flush=True)
    if not only or write:
        rewrite(DOC, render(runs, total_s, load0, budget_s))
        print(f"rewrote the generated part of {DOC.relative_to(ROOT)}", flush=True)
    if total_s > budget_s:
        cpu_min = sum(r.cpu_s for r in runs) / 60
        print(
            f"make bench: over its {budget_s / 60:.0f}-minute budget "
            f"({total_s / 60:.1f} min, {cpu_min:.1f} CPU-min; load {os.getloadavg()[0]:.1f})",
            flush=True,
        )
    return 1 if any(r.error for r in runs) else 0


if __name__ == "__main__":
    sys.exit(main())
