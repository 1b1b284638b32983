"""The log's topics and their JSON Schemas (Foxglove reads JSON messages with JSON Schema).

Every record is a JSON object. Non-finite floats are not valid JSON, so they are written as
``null`` and named in a ``nonfinite`` object (``{"speed_rad_s": "nan"}``, nested keys joined
with ``.``, list items as ``[i]``); :func:`decode` puts them back. Unknown extra fields are
allowed on every topic (``additionalProperties`` is never false), so a newer producer's
record still validates and reads.
"""

from __future__ import annotations

import json
import math
from typing import Any

from hil.mcapio import topics

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

NUMBER = {"type": ["number", "null"]}
INTEGER = {"type": "integer"}
BOOLEAN = {"type": "boolean"}
STRING = {"type": "string"}


def _num(doc: str) -> dict:
    return {**NUMBER, "description": doc}


def _int(doc: str, **bounds: int) -> dict:
    return {**INTEGER, "description": doc, **bounds}


def _bool(doc: str) -> dict:
    return {**BOOLEAN, "description": doc}


NONFINITE = {
    "type": "object",
    "description": "fields written as null because they were NaN or +-inf: path -> 'nan'|'inf'|'-inf'",
    "additionalProperties": {"enum": ["nan", "inf", "-inf"]},
}

#: The per-cycle record (docs/design.md, "One control cycle"). Times are CLOCK_MONOTONIC ns.
CYCLE = {
    "title": "hil.Cycle",
    "description": "one control cycle of the daemon",
    "type": "object",
    "properties": {
        "seq": _int("deadline index n (SYNC carries seq mod 2^16)", minimum=0),
        "t_deadline_ns": _int("absolute deadline of the cycle, CLOCK_MONOTONIC ns"),
        "t_wake_ns": _int("when the loop woke, CLOCK_MONOTONIC ns"),
        "t_sync_ns": _int("SYNC(n) sent, CLOCK_MONOTONIC ns"),
        "t_encoder_ns": {
            "type": ["integer", "null"],
            "description": "ENCODER(n) received, CLOCK_MONOTONIC ns; null when missing",
        },
        "t_command_ns": _int("COMMAND(n) sent, CLOCK_MONOTONIC ns"),
        "plant_time_s": _num("lockstep: simulated plant time t_n"),
        "count": _int("raw encoder count as received (wraps)"),
        "count_unwrapped": _int("unwrapped encoder count"),
        "rig_time_us": _int("rig clock at sampling (u16, wraps)", minimum=0),
        "encoder_status": _int("ENCODER status bits", minimum=0),
        "position_rad": _num("motor angle from the unwrapped count"),
        "speed_rad_s": _num("measured motor speed"),
        "setpoint_rad_s": _num("speed setpoint (offset included)"),
        "error_rad_s": _num("setpoint - speed"),
        "command_raw": _num("controller output before limits"),
        "command_applied": _num("command sent in COMMAND(n) after saturation and rate limit"),
        "command_mode": _int("COMMAND mode: 0 off, 1 torque Nm, 2 voltage", minimum=0),
        "saturated": _bool("the command hit a limit"),
        "rate_limited": _bool("the rate limit acted"),
        "anti_windup_active": _bool("anti-windup changed the integral state this cycle"),
        "integrator_state": _num("the controller's integral state after anti-windup"),
        "compute_us": _num("the supervisor's step, the controller's included (wall time)"),
        "lateness_us": _num("wake time - deadline"),
        "cycle_us": _num("wake-to-COMMAND time"),
        "encoder_missing": _bool("ENCODER(n) was missing or late (last value repeated)"),
        "missed_in_a_row": _int("consecutive missing/late ENCODER frames", minimum=0),
        "skipped_cycles": _int("deadlines skipped before this cycle (overrun)", minimum=0),
        "flags": _int("COMMAND flag bits sent", minimum=0),
        "state": STRING,
        "nonfinite": NONFINITE,
    },
    "required": ["seq"],
}

#: One CAN frame, enough to put it back on a bus.
CAN_FRAME = {
    "title": "hil.CanFrame",
    "description": "one CAN frame as python-can saw it",
    "type": "object",
    "properties": {
        "timestamp_s": _num(
            "python-can Message.timestamp: socketcan gives the kernel receive time, CLOCK_REALTIME s"
        ),
        "arbitration_id": _int("CAN id", minimum=0, maximum=0x1FFFFFFF),
        "is_extended_id": _bool("29-bit id"),
        "is_remote_frame": _bool("RTR frame"),
        "is_error_frame": _bool("error frame"),
        "is_fd": _bool("CAN FD frame"),
        "bitrate_switch": _bool("CAN FD BRS"),
        "error_state_indicator": _bool("CAN FD ESI"),
        "dlc": _int("data length code (bytes for classic CAN)", minimum=0, maximum=64),
        "data": {
            "type": "array",
            "items": {"type": "integer", "minimum": 0, "maximum": 255},
            "description": "payload bytes",
        },
        "direction": {"enum": ["rx", "tx"], "description": "received or sent by this process"},
        "channel": {"type": ["string", "integer", "null"], "description": "python-can channel"},
        "nonfinite": NONFINITE,
    },
    "required": ["arbitration_id", "is_extended_id", "dlc", "data", "direction"],
}

#: foxglove.Log, as published in foxglove/schemas (jsonschema/Log.json).
FOXGLOVE_LOG = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "DEBUG", "const": 1},
                {"title": "INFO", "const": 2},
                {"title": "WARNING", "const": 3},
                {"title": "ERROR", "const": 4},
                {"title": "FATAL", "const": 5},
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}

CONFIG = {
    "title": "hil.Config",
    "description": "the fully resolved experiment config; a new message per accepted change",
    "type": "object",
    "properties": {
        "revision": _int("0 at start, +1 per accepted run-time change", minimum=0),
        "config": {"type": "object", "description": "hil.config.config_to_dict() of the run"},
        "changed": {"type": "array", "items": STRING, "description": "key paths changed"},
        "source": STRING,
    },
    "required": ["revision", "config"],
}

STATS = {
    "title": "hil.Stats",
    "description": "1 Hz timing statistics of the loop",
    "type": "object",
    "properties": {
        "cycles": _int("cycles run so far", minimum=0),
        "window_cycles": _int("cycles in this window", minimum=0),
        "lateness_median_us": _num("median wake lateness in the window"),
        "lateness_p99_us": _num("99th percentile wake lateness"),
        "lateness_max_us": _num("largest wake lateness"),
        "cycle_median_us": _num("median wake-to-COMMAND time"),
        "cycle_p99_us": _num("99th percentile wake-to-COMMAND time"),
        "cycle_max_us": _num("largest wake-to-COMMAND time"),
        "overruns": _int("cycles that missed their deadline", minimum=0),
        "skipped_cycles": _int("deadlines skipped in total", minimum=0),
        "encoder_missing": _int("cycles without a timely ENCODER", minimum=0),
        "log_dropped": _int("records the log sink dropped so far", minimum=0),
        "bus_load": _num("estimated bus load share 0..1"),
        "nonfinite": NONFINITE,
    },
}

PLANT_STATE = {
    "title": "plant.State",
    "description": "the emulator's true plant state, keyed by seq for merging with /hil/cycle",
    "type": "object",
    "properties": {
        "seq": _int("SYNC seq (deadline index) this state belongs to", minimum=0),
        "plant_time_s": _num("plant time"),
        "nonfinite": NONFINITE,
    },
    "required": ["seq"],
}

GENERIC = {"title": "hil.Record", "type": "object", "properties": {"nonfinite": NONFINITE}}

#: topic -> JSON Schema
TOPIC_SCHEMAS: dict[str, dict] = {
    topics.CYCLE: CYCLE,
    topics.CAN_RX: CAN_FRAME,
    topics.CAN_TX: CAN_FRAME,
    topics.CONFIG: CONFIG,
    topics.EVENTS: FOXGLOVE_LOG,
    topics.STATS: STATS,
    topics.PLANT_STATE: PLANT_STATE,
}


def schema_for(topic: str) -> dict:
    """The topic's schema; an unknown topic gets a permissive object schema."""
    return TOPIC_SCHEMAS.get(topic, GENERIC)


# --- foxglove.Log events -------------------------------------------------------------

LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def event(
    level: str | int,
    message: str,
    *,
    name: str = "hil",
    time_ns: int | None = None,
    file: str = "",
    line: int = 0,
) -> dict:
    """A /hil/events record in the foxglove.Log shape; ``level`` by name or number."""
    import time

    lvl = LOG_LEVELS[level.lower()] if isinstance(level, str) else int(level)
    if lvl not in LOG_LEVELS.values():
        raise ValueError(f"log level {level!r} is not one of {sorted(LOG_LEVELS)}")
    t = time.time_ns() if time_ns is None else int(time_ns)
    return {
        "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
        "level": lvl,
        "message": message,
        "name": name,
        "file": file,
        "line": int(line),
    }


# --- JSON with non-finite numbers ------------------------------------------------------


def _no_default(o: object) -> None:
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


try:  # the C encoder made once: json.dumps builds it per call (~0.6 us of 7.8 us)
    from json.encoder import c_make_encoder, encode_basestring

    _C_ENCODER = c_make_encoder(
        None, _no_default, encode_basestring, None, ":", ",", False, False, False
    )
except ImportError:  # pure-Python json (other interpreters)
    _C_ENCODER = None
_SLOW_ENCODE = json.JSONEncoder(separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode
_LAST_RESORT = json.JSONEncoder(
    separators=(",", ":"), allow_nan=False, ensure_ascii=False, default=repr
).encode


def _ENCODE(obj: object) -> str:  # noqa: N802
    return "".join(_C_ENCODER(obj, 0)) if _C_ENCODER is not None else _SLOW_ENCODE(obj)


def _nonfinite_name(x: float) -> str:
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _sanitise(value: Any, path: str, found: dict[str, str]) -> Any:
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        found[path] = _nonfinite_name(value)
        return None
    if isinstance(value, dict):
        return {k: _sanitise(v, f"{path}.{k}" if path else str(k), found) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_sanitise(v, f"{path}[{i}]", found) for i, v in enumerate(value)]
    return value


def _to_plain(value: Any) -> Any:
    """numpy scalars/arrays and bytes to JSON-able values (the rare, slow path)."""
    if isinstance(value, dict):
        return {str(k): _to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_plain(v) for v in value]
    if isinstance(value, bytes | bytearray | memoryview):
        return list(bytes(value))
    if hasattr(value, "tolist"):  # numpy scalar or array
        return _to_plain(value.tolist())
    return value


try:  # 5-10x faster than the stdlib's C encoder for these records (bench/bench_writer.py)
    from orjson import OPT_SERIALIZE_NUMPY as _OPT_NUMPY
    from orjson import dumps as _ORJSON
except ImportError:  # not installed: the stdlib path below does everything
    _ORJSON = None

#: the top-level keys whose value was None in the last record that had some (a guess that
#: makes the common check one lookup: a tx frame's "channel"; any guess is checked in full)
_none_keys: tuple[str, ...] = ()
_MISSING = object()


def _nulls_are_nones(n: int, record: dict) -> bool:
    """True when the ``n`` ``null`` tokens in orjson's output are ``record``'s top-level None
    values: each gives exactly one, so equal counts leave no room for a NaN/inf, a nested
    None or "null" inside a string (those take the exact path)."""
    global _none_keys
    guess = _none_keys
    if n == len(guess):
        for key in guess:
            if record.get(key, _MISSING) is not None:
                break
        else:
            return True
    keys = tuple(k for k, v in record.items() if v is None)
    if len(keys) != n:
        return False
    _none_keys = keys
    return True


def _numpy_encode(record: dict) -> bytes | None:
    """orjson with numpy scalars and arrays (the option costs 0.2 us a call: only on need)."""
    try:
        return _ORJSON(record, None, _OPT_NUMPY)
    except TypeError:
        return None


def encode(record: dict) -> bytes:
    """Record -> compact UTF-8 JSON; NaN/inf become null and are named in ``nonfinite``.

    Fast path: orjson, which writes NaN/inf as a bare ``null``. Its output is kept only when
    it holds no more ``null`` tokens than the record has top-level None values
    (:func:`_nulls_are_nones`); otherwise, and for types orjson refuses (bytes, integers
    beyond 64 bits, non-str keys), the exact stdlib path below. numpy scalars and arrays
    are orjson's too (a controller's numpy.float64 costs ~1.4 us there, ~20 us on the stdlib
    path); a numpy.float32 is written as its shortest float32 digits.
    """
    if _ORJSON is not None:
        try:
            data = _ORJSON(record)
        except TypeError:
            data = _numpy_encode(record)
        # count, not `in`: the faster scan here (0.8 against 1.4 us for a 700-byte record)
        if data is not None and (not (n := data.count(b"null")) or _nulls_are_nones(n, record)):
            return data
    try:
        return _ENCODE(record).encode()
    except (ValueError, TypeError):
        pass
    found: dict[str, str] = {}
    clean = _sanitise(_to_plain(record), "", found)
    if found:
        clean["nonfinite"] = {**clean.get("nonfinite", {}), **found}
    try:
        return _ENCODE(clean).encode()
    except TypeError:  # an object JSON cannot represent: keep its repr rather than lose the record
        return _LAST_RESORT(clean).encode()


_PARSE_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _path_tokens(path: str) -> list[str | int]:
    tokens: list[str | int] = []
    for part in path.split("."):
        while part:
            if part.startswith("["):
                end = part.index("]")
                tokens.append(int(part[1:end]))
                part = part[end + 1 :]
            else:
                cut = part.find("[")
                name, part = (part, "") if cut < 0 else (part[:cut], part[cut:])
                tokens.append(name)
    return tokens


def restore_nonfinite(record: dict, *, keep_flag: bool = False) -> dict:
    """Put the NaN/inf values named in ``nonfinite`` back in place (in place; returns it)."""
    flags = record.get("nonfinite") if keep_flag else record.pop("nonfinite", None)
    if not flags:
        return record
    for path, name in flags.items():
        tokens = _path_tokens(path)
        target: Any = record
        try:
            for t in tokens[:-1]:
                target = target[t]
            target[tokens[-1]] = _PARSE_NONFINITE[name]
        except (KeyError, IndexError, TypeError):
            continue  # a flag for a field that is not there: leave the record as written
    return record


def decode(data: bytes, *, keep_flag: bool = False) -> dict:
    """JSON bytes -> record with non-finite numbers restored."""
    return restore_nonfinite(json.loads(data), keep_flag=keep_flag)


# --- a small JSON Schema checker (the subset these schemas use) ---------------------

_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def validate(value: Any, schema: dict, path: str = "") -> list[str]:
    """Errors of ``value`` (decoded JSON) against ``schema``; empty when it conforms.

    Covers type, properties, required, additionalProperties, items, enum, const, oneOf,
    minimum and maximum: what this module's schemas (and foxglove.Log) use.
    """
    where = path or "<record>"
    errors: list[str] = []
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_TYPES[t](value) for t in types):
            return [f"{where}: {value!r} is not of type {types}"]
    if "const" in schema and value != schema["const"]:
        errors.append(f"{where}: {value!r} != const {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{where}: {value!r} not in {schema['enum']}")
    if "oneOf" in schema:
        matches = sum(not validate(value, s, path) for s in schema["oneOf"])
        if matches != 1:
            errors.append(f"{where}: {value!r} matches {matches} of oneOf, not exactly 1")
    if isinstance(value, int | float) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{where}: {value!r} < minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{where}: {value!r} > maximum {schema['maximum']}")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            if key not in value:
                errors.append(f"{where}: missing required {key!r}")
        extra = schema.get("additionalProperties", True)
        for key, v in value.items():
            sub = f"{path}.{key}" if path else key
            if key in props:
                errors.extend(validate(v, props[key], sub))
            elif extra is False:
                errors.append(f"{where}: unexpected property {key!r}")
            elif isinstance(extra, dict):
                errors.extend(validate(v, extra, sub))
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            errors.extend(validate(v, schema["items"], f"{path}[{i}]"))
    return errors
