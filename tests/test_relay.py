"""The fault-injecting relay of the vcan suite (tests/vcan/relay.py), on the host: its rules
against counts worked out by hand, with sockets that only record what is sent."""

from __future__ import annotations

import io
import json
import random

import pytest

from tests.vcan import relay as R

ENC, CMD, HB = 0x121, 0x131, 0x141


class Recorder:
    """A side's socket: the frames sent on it, as (id, data)."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []

    def send(self, frame: bytes) -> None:
        can_id, dlc, data = R.CAN_FRAME.unpack(frame)
        self.sent.append((can_id, data[:dlc]))


def make(seed: int = 1) -> tuple[R.Relay, Recorder, Recorder]:
    a, b = Recorder(), Recorder()
    return R.Relay({"a": a, "b": b}, io.StringIO(), random.Random(seed), seed), a, b


def frame(i: int) -> bytes:
    return bytes([0, 0, 0, 0, 0, 0, i % 256, 1])


def actions(r: R.Relay) -> list[dict]:
    return [json.loads(line) for line in r.actions.getvalue().splitlines()]


def test_no_rule_forwards_everything_in_order() -> None:
    r, a, b = make()
    for i in range(50):
        r.forward("b2a", ENC, frame(i), 0.0)
        r.forward("a2b", CMD, frame(i), 0.0)
    assert a.sent == [(ENC, frame(i)) for i in range(50)]
    assert b.sent == [(CMD, frame(i)) for i in range(50)]


def test_drops_are_seeded_counted_and_noted_one_line_each() -> None:
    r, a, _ = make(seed=7)
    r.configure({"rules": [{"dir": "b2a", "id": ENC, "drop": 0.1}]})
    for i in range(1000):
        r.forward("b2a", ENC, frame(i), 0.0)
    # the rule's own draws, made here: a frame is dropped when its draw is below the rate
    rng = random.Random(f"7:b2a:{ENC}")
    expected = [i for i in range(1000) if rng.random() < 0.1]
    dropped = [a_["data"] for a_ in actions(r) if a_["action"] == "drop"]
    assert dropped == [frame(i).hex() for i in expected]
    assert len(a.sent) == 1000 - len(expected)
    assert r.counts[f"b2a:{ENC:#x}:drop"] == len(expected)


def test_a_burst_drops_n_in_a_row_from_each_hit() -> None:
    r, a, _ = make()
    r.configure({"rules": [{"dir": "b2a", "id": ENC, "drop": 1.0, "burst": 5}]})
    r.forward("b2a", ENC, frame(0), 0.0)
    r.rules[("b2a", ENC)].drop = 0.0  # no new hit: the burst goes on alone
    for i in range(1, 10):
        r.forward("b2a", ENC, frame(i), 0.0)
    assert [d[6] for _, d in a.sent] == [5, 6, 7, 8, 9]


def test_reorder_sends_the_held_frame_after_the_next_one() -> None:
    r, a, _ = make()
    r.configure({"rules": [{"dir": "b2a", "id": ENC, "reorder": 1.0}]})
    for i in range(6):
        r.forward("b2a", ENC, frame(i), 0.0)
    assert [d[6] for _, d in a.sent] == [1, 0, 3, 2, 5, 4]


def test_a_held_frame_goes_after_hold_s_without_a_successor() -> None:
    r, a, _ = make()
    r.configure({"rules": [{"dir": "b2a", "id": ENC, "reorder": 1.0, "hold_s": 0.5}]})
    r.forward("b2a", ENC, frame(0), 10.0)
    r.due(10.4)
    assert a.sent == []
    r.due(10.5)
    assert a.sent == [(ENC, frame(0))]


def test_delay_releases_at_its_time_in_order() -> None:
    r, a, _ = make()
    r.configure({"rules": [{"dir": "b2a", "id": ENC, "delay_s": 0.04}]})
    r.forward("b2a", ENC, frame(0), 1.0)
    r.forward("b2a", ENC, frame(1), 1.02)
    r.due(1.039)
    assert a.sent == []
    r.due(1.05)
    assert a.sent == [(ENC, frame(0))]
    r.due(1.06)
    assert a.sent == [(ENC, frame(0)), (ENC, frame(1))]
    assert r.next_wait(1.06) == pytest.approx(R.IDLE_WAIT_S)


def test_duplicate_sends_twice() -> None:
    r, a, _ = make()
    r.configure({"rules": [{"dir": "b2a", "id": ENC, "duplicate": 1.0}]})
    r.forward("b2a", ENC, frame(3), 0.0)
    assert a.sent == [(ENC, frame(3))] * 2


def test_taps_note_changes_under_the_mask_and_accept_short_masks() -> None:
    r, _, _ = make()
    r.configure({"taps": [{"dir": "b2a", "id": HB, "mask": "ffff"}]})
    for data in (b"\x00\x05", b"\x00\x05", b"\x05\x05", b"\x05\x06"):
        r.forward("b2a", HB, data, 0.0)
    assert [a_["data"] for a_ in actions(r) if a_["action"] == "tap"] == ["0005", "0505", "0506"]


def test_an_a2b_tap_notes_what_was_delivered_not_what_was_dropped() -> None:
    r, _, b = make()
    taps = [{"dir": "a2b", "id": CMD, "mask": "00000000ffffffff"}]
    r.configure({"rules": [{"dir": "a2b", "id": CMD, "drop": 1.0}], "taps": taps})
    r.forward("a2b", CMD, frame(1), 0.0)
    r.configure({"taps": taps})
    r.forward("a2b", CMD, frame(2), 0.0)
    tapped = [a_["data"] for a_ in actions(r) if a_["action"] == "tap"]
    assert tapped == [frame(2).hex()] and b.sent == [(CMD, frame(2))]


def test_a_counter_injection_counts_up_at_its_rate_on_both_sides() -> None:
    r, a, b = make()
    r.configure({"inject": [{"side": "both", "kind": "counter", "id": 0x110, "rate_hz": 10}]})
    t0 = r.injections[0].next_s
    r.due(t0 + 0.25)  # at t0, t0 + 0.1, t0 + 0.2
    assert [d for _, d in a.sent] == [(s).to_bytes(2, "little") for s in (0, 1, 2)]
    assert a.sent == b.sent


def test_random_injection_leaves_excluded_ids_out() -> None:
    r, a, _ = make()
    ours = list(range(0x100, 0x200))
    r.configure({"inject": [{"side": "a", "kind": "random", "rate_hz": 1000, "exclude": ours}]})
    r.due(r.injections[0].next_s + 0.9995)  # 1000 due: t0 .. t0 + 0.999
    assert len(a.sent) == 1000
    assert not {i for i, _ in a.sent} & set(ours)


def test_bad_requests_are_refused_by_name() -> None:
    r, _, _ = make()
    with pytest.raises(ValueError, match="dir a2b or b2a"):
        r.configure({"rules": [{"dir": "sideways", "id": 1}]})
    assert r.answer({"op": "explode"})["ok"] is False


def test_a_rule_draws_from_its_own_seed_whatever_else_passes() -> None:
    """The i-th ENCODER meets the same draw with or without other traffic and injections."""

    def dropped(with_noise: bool) -> list[str]:
        r, _, _ = make(seed=3)
        r.configure({"rules": [{"dir": "b2a", "id": ENC, "drop": 0.2}]})
        for i in range(300):
            if with_noise:
                r.rng.random()  # the flood's draws
                r.forward("a2b", CMD, frame(i), 0.0)
            r.forward("b2a", ENC, frame(i), 0.0)
        return [a_["data"] for a_ in actions(r) if a_["action"] == "drop"]

    assert dropped(False) == dropped(True) != []
