"""The report as one self-contained HTML page: figures inlined as base64 PNG, no external
URL, the step-metrics table with its band and definitions (hil/metrics.py) in its header."""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence

from hil import metrics

#: the table's columns: (header, key in a step_summaries row, format)
COLUMNS = (
    ("file", "file", "s"),
    ("speed", "speed", "s"),
    ("step at (s)", "t0_s", "g"),
    ("setpoint (rad/s)", "setpoint", "g"),
    ("initial (rad/s)", "initial", ".4g"),
    ("final (rad/s)", "final", ".4g"),
    ("overshoot (%)", "overshoot_pct", ".2f"),
    ("rise 10-90 % (s)", "rise_time_s", ".4g"),
    *(
        (f"settling {k} (s)", f"settling_time_s.{k}", ".4g")
        for k in (f"{b * 100:g}%" for b in metrics.BANDS)
    ),
    ("steady-state error (rad/s)", "steady_state_error", "+.3g"),
    ("saturated (share)", "saturation_share", ".3f"),
    ("IAE (rad)", "iae", ".4g"),
    ("ITAE (rad s)", "itae", ".4g"),
)

STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1150px; color: #222; }
img { max-width: 100%; border: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; }
th { background: #f3f3f3; } td.text { text-align: left; }
pre { white-space: pre-wrap; font-size: 0.85em; background: #fafafa; padding: 0.5em; }
"""


def cell(row: dict, key: str, fmt: str) -> str:
    """A table cell's text: ``a.b`` reads a nested key; None (never reached, not finite) '-'."""
    value: object = row
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    if value is None:
        return "-"
    if isinstance(value, float) and value != value:
        return "nan"
    return format(value, fmt)


def metrics_table(rows: Sequence[dict]) -> str:
    """The step-metrics table: one row per setpoint step and file (and speed source)."""
    bands = ", ".join(f"{b * 100:g} %" for b in metrics.BANDS)
    head = "".join(f"<th>{html.escape(h)}</th>" for h, _, _ in COLUMNS)
    body = []
    for row in rows:
        tds = "".join(
            f'<td class="{"text" if fmt == "s" else "num"}">{html.escape(cell(row, key, fmt))}</td>'
            for _, key, fmt in COLUMNS
        )
        body.append(f'<tr class="step">{tds}</tr>')
    return (
        f'<table class="steps"><caption>Step metrics (hil/metrics.py); settling bands {bands} '
        f"of |final - initial|</caption><thead><tr>{head}</tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def render_page(
    title: str, runs_info: Sequence[dict], figures: Sequence[tuple[str, str, bytes]], rows
) -> str:
    """The whole page. ``figures``: (title, caption, PNG bytes); ``runs_info``: one dict of
    facts per file (shown as a list)."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<ul>",
    ]
    for info in runs_info:
        facts = "; ".join(
            f"{k}: {v}" for k, v in info.items() if k != "file" and v not in ("", None)
        )
        parts.append(f"<li><b>{html.escape(str(info['file']))}</b> — {html.escape(facts)}</li>")
    parts.append("</ul>")
    for fig_title, caption, png in figures:
        data = base64.b64encode(png).decode("ascii")
        parts += [
            f"<h2>{html.escape(fig_title)}</h2>",
            f'<img src="data:image/png;base64,{data}" alt="{html.escape(fig_title)}">',
            f"<p>{html.escape(caption)}</p>",
        ]
    parts += [
        "<h2>Step metrics</h2>",
        "<details open><summary>Definitions (hil/metrics.py)</summary>",
        f"<pre>{html.escape((metrics.__doc__ or '').strip())}</pre></details>",
        metrics_table(rows),
        "</body></html>",
    ]
    return "\n".join(parts)
