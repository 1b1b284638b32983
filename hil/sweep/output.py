"""A sweep's rows as a table (stdout), CSV, strict JSON, and a figure (matplotlib, Agg, the
`report` extra: imported only when a figure is asked for)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path


def columns(rows: Sequence[dict], metrics: Sequence[str]) -> list[str]:
    params: list[str] = []
    for r in rows:
        for k in r["params"]:
            if k not in params:
                params.append(k)
    return ["index", *params, "state", *metrics, "error"]


def flat(row: dict) -> dict:
    return {**{k: v for k, v in row.items() if k != "params"}, **row["params"]}


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def table(rows: Sequence[dict], metrics: Sequence[str]) -> str:
    """A fixed-width text table, one row per point (errors in the last column)."""
    cols = columns(rows, metrics)
    cells = [[_cell(flat(r).get(c)) for c in cols] for r in rows]
    width = [max([len(c)] + [len(x[i]) for x in cells]) for i, c in enumerate(cols)]
    head = "  ".join(c.ljust(w) for c, w in zip(cols, width, strict=True))
    body = [
        "  ".join(x.ljust(w) for x, w in zip(line, width, strict=True)).rstrip() for line in cells
    ]
    return "\n".join([head.rstrip(), *body])


def write_csv(path: str | Path, rows: Sequence[dict], metrics: Sequence[str]) -> None:
    cols = columns(rows, metrics)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in flat(r).items()})


def figure(rows: Sequence[dict], metrics: Sequence[str], path: str | Path) -> None:
    """One panel per metric against the first parameter (a colour per value of the second,
    if any); error rows are left out. Each line's ``gid`` is the metric's name."""
    import matplotlib

    from hil.report.figures import DPI, HEIGHT_IN, WIDTH_IN

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    ok = [r for r in rows if not r["error"]]
    names = columns(rows, ())[1:-2]
    x_name = names[0] if names else "index"
    group = names[1] if len(names) > 1 else None
    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    groups = sorted({r["params"].get(group) for r in ok}, key=str) if group else [None]
    for ax, m in zip(axes, metrics, strict=True):
        for i, g in enumerate(groups[:10]):
            pts = [
                (r["params"].get(x_name, r["index"]), r.get(m))
                for r in ok
                if group is None or r["params"].get(group) == g
            ]
            pts = sorted((x, y) for x, y in pts if isinstance(x, int | float) and y is not None)
            if pts:
                xs, ys = zip(*pts, strict=True)
                label = None if group is None else f"{group} = {g}"
                ax.plot(xs, ys, "o-", ms=3, color=f"C{i}", label=label, gid=m)
        ax.set_xlabel(x_name)
        ax.set_ylabel(m)
        ax.grid(True, alpha=0.3)
    if group is not None and ok:
        axes[0].legend(fontsize="small")
    fig.savefig(path, dpi=DPI)
