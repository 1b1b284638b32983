"""MCAP logging for the daemon, the emulator and ``hil sim``: the public face.

Write::

    from hil.mcaplog import open_sink
    with open_sink("logs", cfg.logging, run_name=cfg.name, metadata={...}) as sink:
        sink.put("/hil/cycle", {"seq": n, "speed_rad_s": w, ...})   # non-blocking, bounded
        sink.put("/can/rx", hil.can_mcap.frame_record(msg, "rx"))
        sink.event("warning", "encoder frame late")                  # /hil/events
    # close(): drains, writes the summary; sink.path is the file, sink.dropped the drops

Read (finished or killed files alike)::

    from hil.mcaplog import LogReader
    for rec in LogReader(path).records("/hil/cycle"): ...

Topics and their JSON Schemas are in :mod:`hil.mcapio.schemas`; the design (writer process,
shared-memory ring, flush interval, recovery) is in docs/logging.md.
"""

from __future__ import annotations

from typing import Any

from hil.mcapio.reader import (
    LoggedMessage,
    LogReader,
    SalvageReport,
    is_complete,
    read_records,
    recover,
    recovered_path,
    salvage,
)
from hil.mcapio.schemas import TOPIC_SCHEMAS, decode, encode, event, schema_for, validate
from hil.mcapio.sink import (
    InlineSink,
    NullSink,
    ProcessSink,
    Sink,
    SinkResult,
    ThreadSink,
    check_free_space,
    expected_log_bytes,
    log_file_name,
    open_sink,
)

CYCLE = "/hil/cycle"
CAN_RX = "/can/rx"
CAN_TX = "/can/tx"
CONFIG = "/hil/config"
EVENTS = "/hil/events"
STATS = "/hil/stats"
PLANT_STATE = "/plant/state"
TOPICS = (CYCLE, CAN_RX, CAN_TX, CONFIG, EVENTS, STATS, PLANT_STATE)


def config_record(
    config: Any, revision: int = 0, *, changed: list[str] | None = None, source: str = ""
) -> dict:
    """A /hil/config record: the fully resolved config (an ExperimentConfig or a plain dict)."""
    if not isinstance(config, dict):
        from hil.config import config_to_dict

        config = config_to_dict(config)
    rec: dict[str, Any] = {"revision": int(revision), "config": config}
    if changed:
        rec["changed"] = list(changed)
    if source:
        rec["source"] = source
    return rec


__all__ = [
    "CAN_RX",
    "CAN_TX",
    "CONFIG",
    "CYCLE",
    "EVENTS",
    "PLANT_STATE",
    "STATS",
    "TOPICS",
    "TOPIC_SCHEMAS",
    "InlineSink",
    "LogReader",
    "LoggedMessage",
    "NullSink",
    "ProcessSink",
    "SalvageReport",
    "Sink",
    "SinkResult",
    "ThreadSink",
    "check_free_space",
    "config_record",
    "decode",
    "encode",
    "event",
    "expected_log_bytes",
    "is_complete",
    "log_file_name",
    "open_sink",
    "read_records",
    "recover",
    "recovered_path",
    "salvage",
    "schema_for",
    "validate",
]
