"""`hil report FILE.mcap [more.mcap ...]`: figures, step metrics and one HTML page."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.commands.common import finite, writing_to
from hil.replay.window import add_window_arguments
from hil.schema import ConfigError

HELP = "plots and step metrics from MCAP logs: PNG figures, one HTML page, --json"
DESCRIPTION = """\
Figures and step metrics of one or more runs (several files are overlaid, one colour each,
the legend naming the file's stem):

  speed.png    setpoint, measured speed and the emulator's true motor speed
  command.png  controller output, command sent, the configured limits, saturation shaded
  error.png    tracking error (setpoint - measured speed)
  timing.png   wake lateness: histogram and over time
  report.html  every figure (inlined) and the step-metrics table, one self-contained page

State changes are marked as vertical lines. The step metrics (hil/metrics.py, the same as
`hil sim` prints) are printed per setpoint step and file, for the measured speed and, where
the plant state is in the file (a `hil sim` log) or in a state log (--plant, or FILE.plant.mcap
beside FILE.mcap), for the true motor speed. A rotated log set is read as one run.
Needs matplotlib: pip install 'hil-fo[report]'.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FILE", help="MCAP logs (a part of a rotated set)")
    p.add_argument(
        "--out", metavar="DIR", help="output folder (default: FILE's stem + '.report' beside it)"
    )
    p.add_argument(
        "--plant",
        action="append",
        metavar="STATE.mcap",
        help="the emulator's state log of a FILE (hil emulate --state-log), in FILE order",
    )
    p.add_argument("--json", action="store_true", help="print the outputs and metrics as JSON")
    add_window_arguments(p)


def _load(args: argparse.Namespace):
    from hil.replay.window import Window, WindowError

    try:
        window = Window.from_args(args)
    except WindowError as exc:
        raise ConfigError("window", "", str(exc)) from None
    plants = args.plant or []
    if len(plants) > len(args.files):
        raise ConfigError("--plant", plants, f"more state logs than FILEs ({len(args.files)})")
    from hil.report.data import load_run

    runs = []
    for i, name in enumerate(args.files):
        for path in (name, *(plants[i : i + 1])):
            if not Path(path).is_file():
                raise ConfigError("FILE", path, "no such file")
        try:
            run = load_run(name, window, plant_log=plants[i] if i < len(plants) else None)
        except ValueError as exc:
            raise ConfigError("FILE", name, str(exc)) from None
        if run.seq.size == 0:
            raise ConfigError(
                "FILE", name, "no /hil/cycle records (in the window): nothing to plot"
            )
        runs.append(run)
    _unique_labels(runs)
    return runs


def _unique_labels(runs) -> None:
    """The legend names files by stem; the same stem twice gets its folder too."""
    seen: dict[str, int] = {}
    for r in runs:
        seen[r.label] = seen.get(r.label, 0) + 1
    for r in runs:
        if seen[r.label] > 1:
            r.label = f"{r.path.parent.name}/{r.label}"


def _rows(runs) -> tuple[list[dict], list[dict]]:
    """The table's rows (file, speed source, metrics) and the --json per-file summaries."""
    from hil.report.data import step_rows

    rows, per_file = [], []
    for run in runs:
        entry = {"file": str(run.path), "label": run.label, "cycles": int(run.seq.size)}
        entry["steps"] = step_rows(run)
        rows += [{"file": run.label, "speed": "measured", **m} for m in entry["steps"]]
        if run.has_plant:
            entry["steps_true_speed"] = step_rows(run, run.plant["motor_speed_rad_s"])
            rows += [{"file": run.label, "speed": "true", **m} for m in entry["steps_true_speed"]]
        per_file.append(entry)
    return rows, per_file


def _info(run) -> dict:
    return {
        "file": run.path.name,
        "cycles": int(run.seq.size),
        "seq": f"{int(run.seq[0])}..{int(run.seq[-1])}",
        "time base": run.time_base,
        "true plant state": run.plant_source or "not logged",
        "setpoint steps": ", ".join(f"{v:g} rad/s at {t:g} s" for t, v in run.steps),
    }


def _print_table(rows: list[dict]) -> None:
    from hil.report.html import COLUMNS, cell

    table = [[h for h, _, _ in COLUMNS]] + [[cell(r, k, f) for _, k, f in COLUMNS] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(COLUMNS))]
    for row in table:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))


def run(args: argparse.Namespace) -> int:
    runs = _load(args)
    try:
        from hil.report.figures import build_figures
    except ImportError as exc:
        print(
            f"hil report: needs matplotlib ({exc}): pip install 'hil-fo[report]'", file=sys.stderr
        )
        return 1
    from hil.report.html import render_page

    first = runs[0].path
    out = (
        Path(args.out)
        if args.out
        else first.with_name(first.name.removesuffix(".mcap") + ".report")
    )
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "exists and is not a folder")
    with writing_to("--out", out):
        out.mkdir(parents=True, exist_ok=True)
    rows, per_file = _rows(runs)
    figures, written = [], []
    for fig in build_figures(runs):
        png = fig.png()
        path = out / f"{fig.name}.png"
        path.write_bytes(png)
        written.append(str(path))
        figures.append((fig.title, fig.caption, png))
    title = "hil report: " + ", ".join(r.label for r in runs)
    page = out / "report.html"
    page.write_text(render_page(title, [_info(r) for r in runs], figures, rows), encoding="utf-8")
    if args.json:
        doc = {"out": str(out), "html": str(page), "figures": written, "runs": per_file}
        print(json.dumps(finite(doc), indent=1, allow_nan=False))
        return 0
    _print_table(rows)
    print(f"wrote {page} and {len(written)} figures in {out}")
    return 0
