"""--start/--end/--topics (hil/replay/window.py) against the mcap library's own reader."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.replay.window import Window, WindowError, add_window_arguments, open_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("window")
    subprocess.run(
        [sys.executable, "-m", "hil", "sim", "--duration", "0.3", "--log-dir", str(out), "-q"],
        check=True,
        cwd=ROOT,
        capture_output=True,
    )
    (path,) = out.glob("*.mcap")
    return path


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_window_arguments(p)
    return p.parse_args(list(argv))


def _mcap_messages(path: Path) -> list[tuple[str, int, dict]]:
    """(topic, log time, record) of every message, read by the mcap library alone."""
    with path.open("rb") as f:
        return [
            (ch.topic, m.log_time, json.loads(m.data))
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def test_no_bounds_reads_every_message(log: Path) -> None:
    got = [(m.topic, m.log_time_ns) for m in Window.from_args(_args()).messages(open_run(log))]
    assert got == [(t, lt) for t, lt, _ in _mcap_messages(log)]


def test_seconds_bounds_select_by_log_time_inclusive(log: Path) -> None:
    msgs = _mcap_messages(log)
    t0 = msgs[0][1]
    lo, hi = t0 + 100_000_000, t0 + 200_000_000
    want = [(t, lt) for t, lt, _ in msgs if lo <= lt <= hi]
    w = Window.from_args(_args("--start", "0.1", "--end", "0.2"))
    assert [(m.topic, m.log_time_ns) for m in w.messages(open_run(log))] == want
    assert want  # the window is not empty by accident


def test_seq_bounds_and_topics(log: Path) -> None:
    w = Window.from_args(_args("--start", "seq:50", "--end", "seq:149", "--topics", "/hil/cycle"))
    seqs = [m.record()["seq"] for m in w.messages(open_run(log))]
    assert seqs == list(range(50, 150))


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (("--start", "soon"), "--start 'soon'"),
        (("--end", "seq:-3"), "--end 'seq:-3'"),
        (("--start", "inf"), "finite"),
        (("--topics", "/hil/cycle,/nope"), "/nope"),
    ],
)
def test_bad_values_name_the_option_and_the_value(argv, needle) -> None:
    with pytest.raises(WindowError, match=needle.replace("[", r"\[")):
        Window.from_args(_args(*argv))


def test_a_missing_log_is_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such log"):
        open_run(tmp_path / "absent.mcap")
