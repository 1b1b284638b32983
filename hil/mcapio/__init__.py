"""MCAP logging for the daemon, the emulator and ``hil sim``: the one public face.

Write::

    from hil.mcapio import open_sink, topics
    with open_sink("logs", cfg.logging, run_name=cfg.name, metadata={...}) as sink:
        sink.put(topics.CYCLE, {"seq": n, "speed_rad_s": w, ...})   # non-blocking, bounded
        sink.put(topics.CAN_RX, frame_record(msg, "rx"))
        sink.event("warning", "encoder frame late")                  # /hil/events
    # close(): drains, writes the summary; sink.path is the file, sink.dropped the drops

Read (finished or killed files alike)::

    from hil.mcapio import LogReader
    for rec in LogReader(path).records(topics.CYCLE): ...

Topic names are in :mod:`hil.mcapio.topics`, their JSON Schemas in :mod:`hil.mcapio.schemas`;
the python-can ``.mcap`` plugin is :mod:`hil.mcapio.can_plugin`. The design (writer process,
shared-memory ring, flush interval, recovery) is in docs/logging.md.

Names are resolved on first use (PEP 562), so the writer process, which imports
``hil.mcapio.writer_proc``, does not pay for the reader, the sinks or python-can.
"""

from __future__ import annotations

import importlib
from typing import Any

from hil.mcapio.topics import (
    CAN_RX,
    CAN_TX,
    CONFIG,
    CYCLE,
    EVENTS,
    FRAME_TOPICS,
    PLANT_STATE,
    STATS,
    TOPICS,
)

#: public name -> the module that defines it
_WHERE = {
    **dict.fromkeys(
        (
            "LoggedMessage",
            "LogReader",
            "PartsReader",
            "parts_of",
            "SalvageReport",
            "is_complete",
            "read_records",
            "recover",
            "recovered_path",
            "salvage",
        ),
        "reader",
    ),
    **dict.fromkeys(
        (
            "TOPIC_SCHEMAS",
            "config_from_log",
            "decode",
            "encode",
            "event",
            "schema_for",
            "validate",
        ),
        "schemas",
    ),
    **dict.fromkeys(
        (
            "InlineSink",
            "NullSink",
            "ProcessSink",
            "Sink",
            "SinkResult",
            "ThreadSink",
            "check_free_space",
            "expected_log_bytes",
            "log_file_name",
            "open_sink",
        ),
        "sink",
    ),
    **dict.fromkeys(
        ("MCAPReader", "MCAPWriter", "frame_from_record", "frame_record"), "can_plugin"
    ),
}


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'hil.mcapio' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"hil.mcapio.{module}"), name)
    globals()[name] = value
    return value


def config_record(
    config: Any,
    revision: int = 0,
    *,
    seq: int | None = None,
    changed: list[str] | None = None,
    source: str = "",
) -> dict:
    """A /hil/config record: the fully resolved config (an ExperimentConfig or a plain dict)
    in its logged form (:func:`hil.mcapio.schemas.config_to_log`: a None is an omitted key;
    ``schemas.config_from_log`` gives back what ``hil.config`` loads), applying from cycle
    ``seq`` (0 for the revision a run starts with)."""
    from hil.mcapio.schemas import config_to_log

    if not isinstance(config, dict):
        from hil.config import config_to_dict

        config = config_to_dict(config)
    rec: dict[str, Any] = {"revision": int(revision), "config": config_to_log(config)}
    if seq is not None:
        rec["seq"] = int(seq)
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
    "FRAME_TOPICS",
    "PLANT_STATE",
    "STATS",
    "TOPICS",
    "config_record",
    *sorted(_WHERE),
]
