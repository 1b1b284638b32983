"""`hil sim` is deterministic where it promises to be: two runs of one config (and one seed)
give bit-for-bit equal records, encoder noise included; another seed gives other records.

Each config runs in process (:func:`~hil.daemon.inprocess_rig.run_sim`, as `hil sim` does)
into a sink that keeps every record and its log time in memory: the MCAP round trip is
tests/test_sim.py's and tests/test_mcaplog.py's business; here it would only cost time.
Floats are compared by their IEEE bits (so -0.0 != 0.0 and NaN == NaN of the same bits).

Compared: every field of every record of /hil/cycle, /can/rx, /can/tx and /plant/state, and
every log time (simulated time in lockstep), except the fields named in :data:`WALL_CLOCK`.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from hil.config import config_to_dict, load_config, parse_config
from hil.daemon.inprocess_rig import run_sim
from hil.mcapio.sink import Sink
from hil.mcapio.topics import CAN_RX, CAN_TX, CYCLE, PLANT_STATE

ROOT = Path(__file__).resolve().parent.parent
TOPICS = (CYCLE, CAN_RX, CAN_TX, PLANT_STATE)
#: fields that are not the simulation's, by topic, and why they may differ between runs
WALL_CLOCK = {
    # perf_counter durations of this cycle's code (how fast the machine ran it), not results
    CYCLE: {"compute_us", "cycle_us"},
    # python-can's virtual bus stamps a received frame with time.time(); the channel name
    # is the run's own private virtual channel (hil-sim-<uuid4>)
    CAN_RX: {"timestamp_s", "channel"},
    # the loop stamps a sent frame with time.time() when it logs it
    CAN_TX: {"timestamp_s"},
    PLANT_STATE: set(),
}
DURATION_S = 3.0  # the pair that must be equal
OTHER_SEED_S = 1.0  # the run with another seed: only has to differ
NOISE_COUNTS = 0.7  # std of the emulator's added count noise (encoder.noise_counts)


class Keep(Sink):
    """Every record of :data:`TOPICS` with its log time, in order, in memory."""

    def __init__(self):
        self.rec: dict[str, list[tuple[int | None, dict]]] = {t: [] for t in TOPICS}

    def put(self, topic, record, log_time_ns=None):
        if topic in self.rec:
            self.rec[topic].append((log_time_ns, dict(record)))
        return True

    dropped = 0

    def close(self):
        return None


def bits(v):
    """A value in a form whose ``==`` is bit-for-bit (floats by their IEEE 754 bytes)."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float):
        return ("float", struct.pack("<d", v))
    if isinstance(v, dict):
        return tuple(sorted((k, bits(x)) for k, x in v.items()))
    if isinstance(v, list | tuple):
        return tuple(bits(x) for x in v)
    return (type(v).__name__, v)


def _config(name: str):
    if name == "fopi":
        d = config_to_dict(load_config(ROOT / "configs" / "dulf_dc_motor.yaml"))
        assert d["controller"]["type"] == "fopi"
    else:
        d = config_to_dict(load_config(ROOT / "configs" / "ma_hori_stable.yaml"))
        assert d["controller"]["type"] == "pidk"
        d["controller"]["realisation"] = "constant_cost"
    d["encoder"]["noise_counts"] = NOISE_COUNTS
    return parse_config(d)


def _run(cfg, seed: int, duration_s: float) -> dict[str, list[tuple[int | None, dict]]]:
    keep = Keep()
    res = run_sim(cfg, keep, duration_s=duration_s, seed=seed).result
    assert res.state == "finished", res.reason
    n = round(duration_s / cfg.timing.period_s)
    assert len(keep.rec[CYCLE]) == len(keep.rec[PLANT_STATE]) == n
    return keep.rec


def _compared(topic: str, records) -> list:
    out = []
    for log_time, rec in records:
        assert WALL_CLOCK[topic] <= rec.keys(), (topic, WALL_CLOCK[topic] - rec.keys())
        out.append((log_time, bits({k: v for k, v in rec.items() if k not in WALL_CLOCK[topic]})))
    return out


@pytest.mark.parametrize("name", ["fopi", "pidk_constant_cost"])
def test_same_seed_equal_bit_for_bit_other_seed_differs(name):
    cfg = _config(name)
    assert cfg.encoder.noise_counts > 0
    a, b = _run(cfg, 1, DURATION_S), _run(cfg, 1, DURATION_S)
    for topic in TOPICS:
        ra, rb = _compared(topic, a[topic]), _compared(topic, b[topic])
        assert len(ra) == len(rb) > 0, topic
        for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
            assert x == y, (topic, i, a[topic][i], b[topic][i])
    # the runs controlled something: the speed rose to the first setpoint's neighbourhood
    target = cfg.setpoint.steps[0][1]
    speeds = np.array([r["speed_rad_s"] for _, r in a[CYCLE]])
    assert speeds.max() > 0.9 * target
    # the noise is on and the seed is what sets it: another seed, other counts and commands
    c = _run(cfg, 2, OTHER_SEED_S)
    n = len(c[CYCLE])
    for field in ("count", "speed_rad_s", "command_applied"):
        same = [
            ra[field] == rc[field] for (_, ra), (_, rc) in zip(a[CYCLE][:n], c[CYCLE], strict=True)
        ]
        assert not all(same), field
    assert [r["data"] for _, r in a[CAN_RX][:50]] != [r["data"] for _, r in c[CAN_RX][:50]]
    # noise-free counts are floor(angle / step); with the noise, many cycles are off by one
    step = 2 * np.pi / cfg.encoder.counts_per_rev
    off = [
        p["count"] != int(np.floor(p["motor_angle_rad"] / step * cfg.encoder.sign))
        for _, p in a[PLANT_STATE]
    ]
    assert 0.1 < np.mean(off) < 0.9
