"""The lockstep transport: one frame sent on one end and received on the other.

Case: ``drivers.inprocess.in_process_pair`` (a new ``can.Message`` with the data copied).
Baseline: python-can's ``virtual`` interface, two buses on one channel (``copy.deepcopy``
of every frame), as ``hil sim`` used before. Alternated round by round in one process;
then a whole ``hil sim`` cycle (in-process rig, no log) with each transport.
"""

from __future__ import annotations

import uuid

import can
import numpy as np

from bench.harness import Comparison, Stats, compare, report
from drivers.inprocess import in_process_pair
from drivers.protocol import ENCODER, Protocol

ROUNDS = 7
CALLS = 5000
SIM_S = 1.0


def _virtual_pair() -> tuple[can.BusABC, can.BusABC]:
    channel = f"bench-{uuid.uuid4().hex}"
    pair = (
        can.Bus(interface="virtual", channel=channel),
        can.Bus(interface="virtual", channel=channel),
    )
    for bus in pair:  # the in-process rig asks its bus how many frames wait (InProcessBus)
        bus.pending = bus.queue.qsize
    return pair


def _round_trip(pair):
    a, b = pair
    msg = Protocol().message(ENCODER, _encoder_values())

    def one() -> None:
        a.send(msg)
        b.recv(0.0)

    return one


def _encoder_values() -> dict:
    codec = Protocol().codecs[ENCODER]
    return {name: 0 for name in (f.name for f in codec.fields)} | {"count": 123456, "seq": 7}


def _sim_cycle_us(transport: str) -> np.ndarray:
    """Per-cycle cost of a NullSink ``hil sim`` with the given transport."""
    import hil.daemon.inprocess_rig as rig_module
    from hil.config import DEFAULT_CONFIG, load_config
    from hil.daemon.inprocess_rig import run_sim
    from hil.mcapio import NullSink

    saved = rig_module.in_process_pair
    if transport == "virtual":
        rig_module.in_process_pair = lambda channel: _virtual_pair()
    try:
        cfg = load_config(DEFAULT_CONFIG)
        res = run_sim(cfg, NullSink(), duration_s=SIM_S).result
    finally:
        rig_module.in_process_pair = saved
    return np.frombuffer(res.cycle_us, dtype=np.float64).copy()


def main() -> None:
    inproc, virtual = in_process_pair("bench"), _virtual_pair()
    frame = compare(
        "frame send+recv: in-process pair",
        _round_trip(inproc),
        "frame send+recv: python-can virtual",
        _round_trip(virtual),
        calls_per_round=CALLS,
        rounds=ROUNDS,
    )
    for bus in (*inproc, *virtual):
        bus.shutdown()
    case, base = [], []
    for _ in range(3):
        case.append(_sim_cycle_us("in-process"))
        base.append(_sim_cycle_us("virtual"))
    sim = Comparison(
        Stats.from_ns("hil sim cycle: in-process pair", np.concatenate(case) * 1e3),
        Stats.from_ns("hil sim cycle: python-can virtual", np.concatenate(base) * 1e3),
        {"config": "ma_hori_stable.yaml, NullSink, wake-to-COMMAND per cycle"},
    )
    report("transport", [frame, sim])


if __name__ == "__main__":
    main()
