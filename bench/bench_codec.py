"""The frame codec: one cycle's SYNC, ENCODER and COMMAND encoded and decoded.

Case: ``drivers.codec.FrameCodec`` (one precompiled ``struct`` layout per message, generated
from the DBC layout), encode and ``decode_valid`` (what ``FrameDecoder`` calls). Baselines,
alternated round by round in one process: cantools ``strict=True`` (encode) with scaling
(decode), as a plain user of cantools calls it; cantools ``strict=False, scaling=False``
(its fastest mode: no range checks, raw values); the same derived layout as one
little-endian integer with shifts and masks (``int.from_bytes``-style arithmetic) instead of
``struct`` items. Then ENCODER alone (issue 12 quotes 12 us strict and 5.1 us non-strict for
it), and the daemon's whole per-frame path: ``Protocol.message`` (a ``can.Message``) and
``FrameDecoder.decode`` for the three frames. Budget (issue 12): the three frames encoded
and decoded <= 3 us in all.
"""

from __future__ import annotations

import cantools

from bench.harness import compare, report
from drivers.codec import FrameCodec
from drivers.dbc_layout import DEFAULT_DBC
from drivers.protocol import COMMAND, DAEMON_RX, ENCODER, RIG_RX, SYNC, FrameDecoder, Protocol

ROUNDS = 15
CALLS = 2000
CYCLE = (SYNC, ENCODER, COMMAND)
VALUES = {
    SYNC: {"seq": 4321},
    ENCODER: {
        "count": -1234567,
        "rig_time_us": 54321,
        "seq": 225,
        "enabled": 1,
        "watchdog_tripped": 0,
        "fault": 0,
        "drive_saturated": 1,
        "booted": 0,
        "sync_lost": 0,
    },
    COMMAND: {
        "value": -0.123456,
        "seq": 4321,
        "mode": 1,
        "enable": 1,
        "fault_reset": 0,
        "saturated": 1,
    },
}


def _ours(codecs: dict[str, FrameCodec], names=CYCLE):
    plan = [(codecs[n].encode, codecs[n].decode_valid, VALUES[n]) for n in names]

    def one() -> None:
        for encode, decode, values in plan:
            decode(encode(values))

    return one


def _cantools(db, names=CYCLE, *, strict: bool):
    plan = [(db.get_message_by_name(n), VALUES[n]) for n in names]
    if strict:

        def one() -> None:
            for m, values in plan:
                m.decode(m.encode(values, strict=True), decode_choices=False)

    else:

        def one() -> None:
            for m, values in plan:
                m.decode(
                    m.encode(values, scaling=False, strict=False),
                    decode_choices=False,
                    scaling=False,
                )

    return one


def _frames(proto: Protocol):
    """The daemon's and the emulator's calls: a can.Message out, FrameDecoder.decode in."""
    daemon, rig = FrameDecoder(proto, DAEMON_RX), FrameDecoder(proto, RIG_RX)
    plan = [(n, VALUES[n], daemon if n == ENCODER else rig) for n in CYCLE]
    message = proto.message

    def one() -> None:
        for name, values, decoder in plan:
            decoder.decode(message(name, values))

    return one


def main() -> None:
    proto = Protocol()
    db = cantools.database.load_file(str(DEFAULT_DBC))
    one_int = {n: FrameCodec(proto.layouts[n], one_integer=True) for n in CYCLE}
    for n in CYCLE:  # the same bytes and values, or the figures mean nothing
        data = proto.codecs[n].encode(VALUES[n])
        assert data == db.get_message_by_name(n).encode(VALUES[n], strict=True)
        assert one_int[n].encode(VALUES[n]) == data
        expected = db.get_message_by_name(n).decode(data, decode_choices=False)
        assert proto.codecs[n].decode_valid(data) == one_int[n].decode_valid(data) == expected
    runs = dict(calls_per_round=CALLS, rounds=ROUNDS)
    ours = _ours(proto.codecs)
    results = [
        compare(
            "3 frames enc+dec: struct layout",
            ours,
            "3 frames: cantools strict",
            _cantools(db, strict=True),
            **runs,
        ),
        compare(
            "3 frames enc+dec: struct layout",
            ours,
            "3 frames: cantools strict=False scaling=False",
            _cantools(db, strict=False),
            **runs,
        ),
        compare(
            "3 frames enc+dec: struct layout",
            ours,
            "3 frames: one integer, shifts and masks",
            _ours(one_int),
            **runs,
        ),
        compare(
            "ENCODER enc+dec: struct layout",
            _ours(proto.codecs, (ENCODER,)),
            "ENCODER: cantools strict",
            _cantools(db, (ENCODER,), strict=True),
            **runs,
        ),
        compare(
            "ENCODER enc+dec: struct layout",
            _ours(proto.codecs, (ENCODER,)),
            "ENCODER: cantools strict=False scaling=False",
            _cantools(db, (ENCODER,), strict=False),
            **runs,
        ),
        compare(
            "3 frames: Protocol.message + FrameDecoder",
            _frames(proto),
            "3 frames enc+dec: struct layout",
            ours,
            **runs,
        ),
    ]
    results[0].extra["budget"] = "3 frames encoded and decoded <= 3 us (issue 12)"
    results[-1].extra["what"] = "the daemon's per-frame path: can.Message built, frame checked"
    report("codec", results)


if __name__ == "__main__":
    main()
