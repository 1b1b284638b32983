"""``hil log export FILE --csv DIR``: each topic of a log as one CSV, for analysis elsewhere.

One file per topic (``/hil/cycle`` -> ``hil_cycle.csv``), a header row, one row per
message, the first column ``log_time_ns``. Nested keys are joined with ``.``
(``config.limits.output_max``); an array of numbers, bools or strings is ONE cell, its
items separated by spaces (``data`` = ``"1 0 255"``); an array holding objects or arrays is
one cell of JSON. NaN and +-inf are written ``nan``, ``inf``, ``-inf`` (restored from the
record's ``nonfinite`` map); a missing field is an empty cell; bools are ``true``/``false``;
floats are written with ``repr`` (they read back bit for bit).
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable
from pathlib import Path

from hil.replay.window import Window

TIME_COLUMN = "log_time_ns"


def csv_name(topic: str) -> str:
    """``/hil/cycle`` -> ``hil_cycle.csv``."""
    return topic.strip("/").replace("/", "_") + ".csv"


def _scalar(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # 'nan', 'inf', '-inf' and round-trip digits
    return str(v)


def _is_scalar(v) -> bool:
    return v is None or isinstance(v, bool | int | float | str)


def flatten(record: dict, prefix: str = "") -> dict[str, str]:
    """A record as ``column -> cell text`` (the rules in the module docstring)."""
    out: dict[str, str] = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, list):
            if all(_is_scalar(v) for v in value):
                out[name] = " ".join(_scalar(v) for v in value)
            else:
                out[name] = json.dumps(value, allow_nan=True)
        else:
            out[name] = _scalar(value)
    return out


def _columns(reader, window: Window) -> dict[str, dict[str, None]]:
    """topic -> its columns in first-seen order (the union over its records)."""
    cols: dict[str, dict[str, None]] = {}
    for m in window.messages(reader):
        seen = cols.setdefault(m.topic, {TIME_COLUMN: None})
        for k in flatten(m.record()):
            seen.setdefault(k, None)
    return cols


def export_csv(reader, out_dir: str | Path, window: Window | None = None) -> dict[str, Path]:
    """Write every topic of ``reader`` inside ``window`` to ``out_dir``; topic -> CSV path.

    Two passes over the log (columns, then rows), so memory stays bounded on long runs. Each
    CSV is written to a temporary name and renamed when complete."""
    window = window or Window()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cols = _columns(reader, window)
    writers, files, paths = {}, {}, {}
    try:
        for topic, names in cols.items():
            paths[topic] = out / csv_name(topic)
            f = open(paths[topic].with_suffix(".csv.tmp"), "w", newline="", encoding="utf-8")  # noqa: SIM115
            files[topic] = f
            writers[topic] = csv.DictWriter(f, fieldnames=list(names), restval="")
            writers[topic].writeheader()
        for m in window.messages(reader):
            writers[m.topic].writerow({TIME_COLUMN: str(m.log_time_ns), **flatten(m.record())})
    finally:
        for f in files.values():
            f.close()
    for p in paths.values():
        os.replace(p.with_suffix(".csv.tmp"), p)
    return paths


def existing(out_dir: str | Path, topics: Iterable[str]) -> list[Path]:
    """The CSVs an export of ``topics`` would overwrite."""
    return [p for t in topics if (p := Path(out_dir) / csv_name(t)).exists()]
