"""scripts/soak.py's verdict arithmetic on made-up runs whose answer is known by construction:
a lost record, a duplicate, a skipped deadline accounted for, a wrap with and without a
re-anchor, a known RSS line, the 5-minute windows."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "soak", Path(__file__).resolve().parent.parent / "scripts" / "soak.py"
)
soak = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(soak)

M = 1 << 16


def test_skipped_deadlines_are_accounted_and_a_lost_record_is_not() -> None:
    seq = np.array([0, 1, 2, 5, 6, 7])
    skipped = np.array([0, 0, 0, 2, 0, 0])  # the record at 5 says 3 and 4 were skipped
    r = soak.seq_accounting(seq, skipped)
    assert r["ok"] and r["lost_records"] == 0 and r["skipped_deadlines"] == 2
    lost = np.array([0, 0, 0, 1, 0, 0])  # only one said skipped: one record lost
    r = soak.seq_accounting(seq, lost)
    assert not r["ok"] and r["lost_records"] == 1


def test_a_duplicate_or_backwards_seq_fails() -> None:
    r = soak.seq_accounting(np.array([0, 1, 1, 2]), np.zeros(4, dtype=int))
    assert not r["ok"] and r["duplicate_or_backwards"] == 1


def _cycles(n: int) -> dict[str, np.ndarray]:
    seq = np.arange(n)
    return {"seq": seq, "encoder_missing": np.zeros(n, dtype=bool)}


def test_two_wraps_handled() -> None:
    n = 2 * M + 10
    cyc = _cycles(n)
    plant = np.stack([cyc["seq"] % M, cyc["seq"]], axis=1)  # wire seq, unwrapped tick
    r = soak.seq_wraps(cyc, plant, M, 1000)
    assert r["ok"] and r["wraps_crossed"] == 2 and r["wraps_seen_by_emulator"] == 2


def test_a_re_anchor_at_the_wrap_and_a_missing_encoder_are_caught() -> None:
    n = M + 10
    cyc = _cycles(n)
    tick = cyc["seq"].copy()
    tick[M:] -= M - 1  # the emulator took the wrap as a restart: one step on
    plant = np.stack([cyc["seq"] % M, tick], axis=1)
    r = soak.seq_wraps(cyc, plant, M, 1000)
    assert not r["ok"] and r["wraps_mishandled_by_emulator"] == 1
    cyc["encoder_missing"][M] = True
    plant = np.stack([cyc["seq"] % M, cyc["seq"]], axis=1)
    r = soak.seq_wraps(cyc, plant, M, 1000)
    assert not r["ok"] and r["wraps_without_encoder"] == [M]


def test_a_stall_across_the_wrap_is_clamped_not_mishandled() -> None:
    """The emulator catches up at most max_catch_up ticks per SYNC (a 3000-deadline stall
    straddling the wrap advances it by 1000): the documented re-anchor."""
    seq = np.concatenate([np.arange(M - 1500), np.arange(M + 1500, M + 1510)])
    cyc = {"seq": seq, "encoder_missing": np.zeros(seq.size, dtype=bool)}
    tick = seq.copy()
    tick[M - 1500 :] -= 3001 - 1000  # one step of 1000 where the seq stepped 3001
    r = soak.seq_wraps(cyc, np.stack([seq % M, tick], axis=1), M, 1000)
    assert r["ok"] and r["wraps_in_a_stall_clamped"] == 1
    r = soak.seq_wraps(cyc, np.stack([seq % M, seq], axis=1), M, 1000)  # no clamp: wrong
    assert not r["ok"] and r["wraps_mishandled_by_emulator"] == 1


def test_no_wrap_crossed_is_no_pass() -> None:
    cyc = _cycles(100)
    r = soak.seq_wraps(cyc, np.stack([cyc["seq"], cyc["seq"]], axis=1), M, 1000)
    assert not r["ok"] and r["wraps_crossed"] == 0


def test_the_rss_slope_of_a_known_line_after_the_settling_minute() -> None:
    t = np.arange(0.0, 3600.0, 1.0)
    kb = 100_000 + 240.0 * t / 3600.0  # 240 kB an hour
    kb[t < soak.RSS_SETTLE_S] += 5000  # start-up allocations: not fitted
    assert soak.rss_slope_kb_per_h(list(zip(t, kb, strict=True))) == pytest.approx(240.0)


def test_timing_windows_split_by_deadline_index() -> None:
    period = 0.001
    per = round(soak.WINDOW_S / period)
    seq = np.arange(2 * per)
    lat = np.where(seq < per, 10.0, 30.0)
    cyc = {
        "seq": seq,
        "lateness_us": lat,
        "cycle_us": lat * 2,
        "skipped_cycles": np.where(seq == per + 1, 3, 0),
    }
    w = soak.timing_windows(cyc, period)
    assert [x["window_min"] for x in w] == ["0-5", "5-10"]
    assert w[0]["lateness_us"]["max"] == 10.0 and w[1]["wake_to_command_us"]["median"] == 60.0
    assert (w[0]["skipped_deadlines"], w[1]["skipped_deadlines"], w[1]["overruns"]) == (0, 3, 1)
