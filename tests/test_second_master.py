"""A second master on the bus: a SYNC the daemon did not send is seen, counted and FAULTs.

SocketCAN never loops a socket's own frames back to it (receive_own_messages off), so a SYNC
on the daemon's socket is another master's: the rig answers both, and an answer to theirs
whose seq collides with the cycle's would be taken for our measurement (found by the vcan
fault suite, docs/faults.md). The rule (docs/daemon.md, "Faults"): counted ``foreign_sync``,
an event at the 1st, 10th, 100th, ..., and a FAULT in armed, running and stopping.
"""

from __future__ import annotations

import math

import can

from drivers.protocol import SYNC, Protocol
from tests.test_foreign_frames import sim_with


def _run(at_encoder: set[int], *, armed: bool):
    """``hil sim``'s loop with another master's SYNC on the wire just before the ENCODERs
    numbered in ``at_encoder``; the result, the rig link, the SYNCs sent."""
    sent: list[int] = []

    def second_master(k: int, proto: Protocol) -> list[can.Message]:
        if k not in at_encoder:
            return []
        sent.append(k)
        return [proto.message(SYNC, {"seq": 40000 + k})]

    res, loop, _ = sim_with(second_master, armed=armed, ramp_at_end=False)
    return res, loop.rig, len(sent)


def _master_events(res) -> list[str]:
    return [m for _, m in res.events if "another master's SYNC on the bus (seq" in m]


def test_no_other_master_nothing_counted() -> None:
    """The daemon's own SYNCs (300 of them) never reach its own socket."""
    res, link, _ = _run(set(), armed=True)
    assert res.state == "finished" and res.cycles == 300
    assert link.foreign_sync == 0 and not _master_events(res)


def test_a_foreign_sync_while_running_faults_in_that_cycle() -> None:
    res, link, sent = _run({50}, armed=True)
    assert sent == 1 and link.foreign_sync == 1
    assert res.state == "fault" and "another master" in res.reason, res.reason
    assert "seq 40050" in res.reason
    assert res.cycles == 50  # the ENCODER of cycle 49 came behind it: FAULT in that cycle


def test_foreign_syncs_while_not_armed_are_counted_with_bounded_events_no_fault() -> None:
    """Not armed (ready): no FAULT, every SYNC counted, events only at 1, 10, 100: as many as
    the decimal powers up to the count (a flood cannot flood the log)."""
    every = set(range(1, 151))
    res, link, sent = _run(every, armed=False)
    assert sent == 150 and link.foreign_sync == 150
    assert res.state == "finished", res.reason
    assert len(_master_events(res)) == math.floor(math.log10(150)) + 1
