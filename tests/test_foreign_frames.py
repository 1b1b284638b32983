"""Foreign traffic on a shared bus never costs a measurement.

Other nodes' frames, extended-id frames and error frames arriving before the ENCODER are
skipped (counted) by the receive path; the ENCODER behind them is still this cycle's
measurement. A probe found three of them per cycle made ``hil sim`` FAULT at cycle 12.
"""

from __future__ import annotations

import can

from drivers.bus import RigBus
from drivers.inprocess import in_process_pair
from drivers.protocol import DAEMON_RX, ENCODER, Protocol
from hil.config import DEFAULT_CONFIG, load_config
from hil.daemon.inprocess_rig import InProcessRig
from hil.daemon.loop import ControlLoop
from hil.daemon.timing import SimulatedClock


def _foreign(proto: Protocol) -> list[can.Message]:
    """A standard-id frame of another node, an extended-id frame, an error frame."""
    other = max(proto.ids.values()) + 1
    return [
        can.Message(arbitration_id=other, is_extended_id=False, data=b"\x01\x02"),
        can.Message(arbitration_id=proto.ids[ENCODER], is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8, data=bytes(8)),
    ]


def test_a_poll_skips_foreign_frames_to_the_frame_behind_them() -> None:
    proto = Protocol()
    daemon_raw, rig_raw = in_process_pair("t")
    bus = RigBus(daemon_raw, can_filters=proto.filters(DAEMON_RX))
    enc = proto.message(ENCODER, {f.name: 0 for f in proto.codecs[ENCODER].fields})
    for m in (*_foreign(proto), enc):
        rig_raw.send(m)
    got = bus.recv(0.0)
    assert got is not None and got.arbitration_id == proto.ids[ENCODER]
    assert not got.is_extended_id
    assert bus.recv(0.0) is None
    assert bus.stats["foreign"] == 2 and bus.stats["error_frames"] == 1
    daemon_raw.shutdown()
    rig_raw.shutdown()


def sim_with(on_encoder, *, armed: bool = True, duration_s: float = 0.3, ramp_at_end=True):
    """``hil sim``'s loop (the default config, the in-process rig) where, before each ENCODER
    the rig sends, the frames ``on_encoder(k, proto)`` go on the wire (k counts ENCODERs
    from 1); the loop's result, the loop and the rig."""
    cfg = load_config(DEFAULT_CONFIG)
    proto = Protocol(cfg.bus.node_id, cfg.bus.id_base)
    clock = SimulatedClock()
    holder: dict[str, object] = {"n": 0}

    def tamper(msg: can.Message) -> can.Message:
        rig = holder.get("rig")
        if rig is not None and msg.arbitration_id == proto.ids[ENCODER]:
            holder["n"] += 1
            for m in on_encoder(holder["n"], proto):
                rig._rig_raw.send(m)  # on the wire just before this ENCODER
        return msg

    rig = InProcessRig(cfg, clock, tamper=tamper, protocol=proto)
    holder["rig"] = rig
    try:
        loop = ControlLoop(
            cfg,
            rig,
            clock,
            duration_s=duration_s,
            protocol=proto,
            answers_synchronously=True,
            armed=armed,
            ramp_at_end=ramp_at_end,
        )
        res = loop.run()
    finally:
        rig.shutdown()
    return res, loop, rig


def test_hil_sim_with_three_foreign_frames_before_every_encoder_misses_nothing() -> None:
    res, _, rig = sim_with(lambda k, proto: _foreign(proto), ramp_at_end=False)
    assert res.state == "finished", res.reason
    assert res.cycles == 300
    assert res.encoder_missing == 0
    assert res.bus["foreign"] == 2 * 300 and res.bus["error_frames"] == 300
    assert rig.emulator.counters()["syncs"] == res.cycles  # the rig saw every SYNC


def test_an_error_passive_controller_faults_a_running_loop_at_that_cycle() -> None:
    """A SocketCAN error frame saying the controller went error-passive (linux/can/error.h:
    class CAN_ERR_CRTL, data[1] CAN_ERR_CRTL_TX_PASSIVE) reaches the loop before the 50th
    ENCODER: FAULT in that cycle, with the cause; the error frames before it (no such bit)
    did not."""
    from drivers.bus import CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE

    def error_frame(k: int, proto: Protocol) -> list[can.Message]:
        passive = CAN_ERR_CRTL_TX_PASSIVE if k == 50 else 0
        data = bytes([0, passive, 0, 0, 0, 0, 0, 0])
        return [can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, dlc=8, data=data)]

    res, _, _ = sim_with(error_frame)
    assert res.state == "fault" and "error-passive" in res.reason, res.reason
    assert res.bus["error_passive"] == 1 and res.bus["error_frames"] >= 50
    assert res.cycles == 50  # the ENCODER of cycle 49 came behind it: FAULT in that cycle
