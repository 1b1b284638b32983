"""The report's figures as matplotlib ``Figure`` objects (Agg, no display), one or more runs
overlaid, one colour per file (legend: the file's stem).

Each plotted line carries a ``gid`` ``"<label>|<field>"`` naming the log field it draws, so a
test can read every figure back against the log. matplotlib is imported here only: ``hil``
starts without it (the ``report`` extra).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.report.data import RunData

WIDTH_IN, HEIGHT_IN, DPI = 11.0, 4.2, 100  # 1100 px wide: readable at 100 % in a browser
LATENESS_BINS = 60
ENVELOPE_BUCKETS = 2000  # per line: ~2 points per pixel column at 1100 px


@dataclass
class ReportFigure:
    """One figure: a file name (no suffix), a title for the page, what to read in it."""

    name: str
    title: str
    caption: str
    figure: object  # matplotlib.figure.Figure

    def png(self) -> bytes:
        buf = io.BytesIO()
        self.figure.savefig(buf, format="png", dpi=DPI)
        return buf.getvalue()


def _new_figure(ncols: int = 1):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, list(axes)


def _colour(i: int) -> str:
    return f"C{i % 10}"


def _dark(colour: str) -> tuple[float, float, float]:
    """The same hue, half as bright: a second line of one file that stays its colour."""
    from matplotlib.colors import to_rgb

    return tuple(0.5 * x for x in to_rgb(colour))


def _time_label(runs: Sequence[RunData]) -> str:
    bases = {r.time_base for r in runs if r.time_base}
    return f"time (s, {bases.pop()})" if len(bases) == 1 else "time (s)"


def envelope(y: np.ndarray, buckets: int = ENVELOPE_BUCKETS) -> np.ndarray:
    """Indices of the samples to draw: in each of ``buckets`` equal runs of samples (the
    remainder a run of its own), the first, the smallest and the largest, and the last
    sample; every NaN too, so a gap stays a gap. The line drawn spans the data's exact min
    and max and looks as the full line does at screen resolution; fewer than 4 samples per
    bucket are drawn whole."""
    n = y.size
    if n <= 4 * buckets:
        return np.arange(n)
    width = n // buckets
    starts = np.arange(0, n, width)
    keep = [starts, np.minimum(starts + width, n) - 1]
    finite = np.where(np.isfinite(y), y, np.nan)
    for values, pick in ((np.where(np.isnan(finite), np.inf, finite), np.argmin),
                         (np.where(np.isnan(finite), -np.inf, finite), np.argmax)):  # fmt: skip
        main = values[: buckets * width].reshape(buckets, width)
        keep.append(starts[:buckets] + pick(main, axis=1))
        if n > buckets * width:
            keep.append(np.array([buckets * width + int(pick(values[buckets * width :]))]))
    keep.append(np.flatnonzero(~np.isfinite(y)))
    return np.unique(np.concatenate(keep))


def changes(y: np.ndarray) -> np.ndarray:
    """Indices where a piecewise-constant ``y`` changes (and the first and last): drawn
    ``steps-post`` they give the same line as every sample."""
    if y.size < 3:
        return np.arange(y.size)
    same = (y[1:] == y[:-1]) | (np.isnan(y[1:]) & np.isnan(y[:-1]))
    return np.unique(np.r_[0, np.flatnonzero(~same) + 1, y.size - 1])


def _plot(ax, run: RunData, key: str, y: np.ndarray, label: str, colour: str, **kw) -> None:
    idx = changes(y) if kw.get("drawstyle") == "steps-post" else envelope(y)
    (line,) = ax.plot(run.t_s[idx], y[idx], color=colour, label=f"{run.label}: {label}", **kw)
    line.set_gid(f"{run.label}|{key}")


def _mark_events(ax, runs: Sequence[RunData]) -> None:
    """State changes as dotted vertical lines (one label per instant), warnings/stop dashed."""
    for i, run in enumerate(runs):
        groups: dict[float, list[str]] = {}
        for t, text in run.transitions:
            groups.setdefault(round(t, 6), []).append(text)
        for t, texts in groups.items():
            states = [texts[0].split(" -> ")[0]] + [x.split(" -> ")[1] for x in texts]
            ax.axvline(t, color=_colour(i), linestyle=":", linewidth=1.0, alpha=0.8)
            ax.annotate(
                " -> ".join(states),
                (t, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(3, -3),
                textcoords="offset points",
                va="top",
                fontsize=8,
                color=_colour(i),
                rotation=90,
                bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 1},
            )
        for t, _text in run.notes:
            ax.axvline(t, color=_colour(i), linestyle="--", linewidth=0.8, alpha=0.6)


def speed_figure(runs: Sequence[RunData]) -> ReportFigure:
    fig, (ax,) = _new_figure()
    for i, run in enumerate(runs):
        c = _colour(i)
        _plot(
            ax,
            run,
            "setpoint_rad_s",
            run.cycle["setpoint_rad_s"],
            "setpoint",
            c,
            drawstyle="steps-post",
            linewidth=1.0,
            alpha=0.7,
            linestyle="--",
        )
        _plot(
            ax,
            run,
            "speed_rad_s",
            run.cycle["speed_rad_s"],
            "measured speed",
            c,
            linewidth=1.0,
            alpha=0.5,
        )
        if run.has_plant:
            _plot(
                ax,
                run,
                "plant.motor_speed_rad_s",
                run.plant["motor_speed_rad_s"],
                "true motor speed (plant)",
                _dark(c),
                linewidth=1.0,
            )
    _mark_events(ax, runs)
    ax.set_title("Motor speed: setpoint, measured (encoder) and true plant speed")
    ax.set_xlabel(_time_label(runs))
    ax.set_ylabel("speed (rad/s)")
    ax.legend(loc="best", fontsize=8)
    return ReportFigure(
        "speed",
        "Setpoint and speed",
        "Dashed: the setpoint; light: the speed the daemon measured from the encoder (its "
        "quantisation shows as noise); dark: the emulator's true motor speed (where the plant "
        "state was logged). Vertical dotted "
        "lines: state changes; dashed: warnings and the stop.",
        fig,
    )


def saturated_spans(t: np.ndarray, saturated: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times of each run of saturated cycles; a run ends at the first cycle
    that is not saturated (or at the last cycle)."""
    sat = np.r_[False, np.nan_to_num(saturated) > 0, False]
    d = np.diff(sat.astype(np.int8))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    last = t.size - 1
    return [(float(t[a]), float(t[min(b, last)])) for a, b in zip(starts, ends, strict=True)]


def _shade_saturation(ax, run: RunData, colour: str) -> None:
    from matplotlib.collections import PolyCollection

    spans = saturated_spans(run.t_s, run.cycle["saturated"])
    if spans:
        boxes = [[(a, 0.0), (b, 0.0), (b, 1.0), (a, 1.0)] for a, b in spans]
        coll = PolyCollection(
            boxes,
            transform=ax.get_xaxis_transform(),
            facecolor=colour,
            alpha=0.15,
            linewidth=0,
            label=f"{run.label}: saturated",
        )
        coll.set_gid(f"{run.label}|saturated")
        ax.add_collection(coll)


def command_figure(runs: Sequence[RunData]) -> ReportFigure:
    fig, (ax,) = _new_figure()
    units = {r.command_unit for r in runs}
    for i, run in enumerate(runs):
        c = _colour(i)
        _shade_saturation(ax, run, c)
        _plot(
            ax,
            run,
            "command_raw",
            run.cycle["command_raw"],
            "controller output (before limits)",
            c,
            linewidth=0.7,
            alpha=0.5,
        )
        _plot(
            ax,
            run,
            "command_applied",
            run.cycle["command_applied"],
            "command sent",
            c,
            linewidth=1.2,
        )
        for key, arr, what in (
            ("limits.output_max", run.output_max, "upper limit"),
            ("limits.output_min", run.output_min, "lower limit"),
        ):
            _plot(ax, run, key, arr, what, c, linestyle="--", linewidth=1.0, drawstyle="steps-post")
    _mark_events(ax, runs)
    ax.set_title("Command: controller output, command sent, its limits, saturation shaded")
    ax.set_xlabel(_time_label(runs))
    ax.set_ylabel(f"command ({units.pop() if len(units) == 1 else ', '.join(sorted(units))})")
    ax.legend(loc="best", fontsize=8)
    return ReportFigure(
        "command",
        "Command, limits and saturation",
        "Thin: the controller's output before the limits; thick: the command sent in COMMAND; "
        "dashed: the configured output limits (each /hil/config revision from the cycle where "
        "it applies); shaded: cycles whose command hit a limit.",
        fig,
    )


def error_figure(runs: Sequence[RunData]) -> ReportFigure:
    fig, (ax,) = _new_figure()
    for i, run in enumerate(runs):
        _plot(
            ax,
            run,
            "error_rad_s",
            run.cycle["error_rad_s"],
            "setpoint - measured speed",
            _colour(i),
            linewidth=1.0,
        )
    ax.axhline(0.0, color="black", linewidth=0.6)
    _mark_events(ax, runs)
    ax.set_title("Tracking error: setpoint - measured speed")
    ax.set_xlabel(_time_label(runs))
    ax.set_ylabel("tracking error (rad/s)")
    ax.legend(loc="best", fontsize=8)
    return ReportFigure(
        "error",
        "Tracking error",
        "The setpoint minus the measured speed, per cycle: spikes at each step, then the "
        "approach to zero; a lasting offset is a steady-state error.",
        fig,
    )


def timing_figure(runs: Sequence[RunData]) -> ReportFigure:
    fig, (hist, over) = _new_figure(ncols=2)
    for i, run in enumerate(runs):
        late = run.cycle["lateness_us"]
        finite = late[np.isfinite(late)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            counts, edges = np.histogram(finite, bins=LATENESS_BINS, range=(lo, hi or lo + 1.0))
            patch = hist.stairs(counts, edges, color=_colour(i), label=run.label, linewidth=1.2)
            patch.set_gid(f"{run.label}|lateness_us")
        _plot(over, run, "lateness_us", late, "wake lateness", _colour(i), linewidth=0.8)
    hist.set_yscale("symlog", linthresh=1.0)
    hist.set_title("Wake lateness histogram")
    hist.set_xlabel("wake lateness: wake - deadline (µs)")
    hist.set_ylabel("cycles")
    hist.legend(loc="best", fontsize=8)
    over.set_title("Wake lateness over the run")
    over.set_xlabel(_time_label(runs))
    over.set_ylabel("wake lateness (µs)")
    _mark_events(over, runs)
    return ReportFigure(
        "timing",
        "Loop timing",
        "How late the loop woke after each cycle's deadline. Left: the distribution (log count "
        "scale: single late cycles show); right: over time, to tell a steady jitter from "
        "bursts. A lockstep `hil sim` run has simulated time: lateness 0.",
        fig,
    )


def build_figures(runs: Sequence[RunData]) -> list[ReportFigure]:
    """Every figure of the report, for one or more runs overlaid."""
    return [speed_figure(runs), command_figure(runs), error_figure(runs), timing_figure(runs)]
