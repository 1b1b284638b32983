"""The log's topics and their JSON Schemas (Foxglove reads JSON messages with JSON Schema).

Every record is a JSON object, and every schema is one Foxglove's JSON-schema parser
(``parseJsonSchema`` of @foxglove/studio-base, tests/test_foxglove.py runs it) accepts, so
every numeric field can be plotted: plain types only (never a type array such as
``["number", "null"]``), ``properties`` on every object, a ``type`` on every enum, every field
of every record declared. A missing value is an omitted field, never ``null``: the encoder
drops top-level None values, and a NaN/inf (not valid JSON) is omitted and named in a
``nonfinite`` object (``{"speed_rad_s": "nan"}``, nested keys joined with ``.``, list items as
``[i]``, where it is written as ``null`` since a list keeps its positions); :func:`decode`
puts them back. Unknown extra fields are allowed on every topic (``additionalProperties`` is
never false), so a newer producer's record still validates and reads. The rules, the file's
metadata (``hil.log``: ``schema_version`` :data:`LOG_SCHEMA_VERSION`, ``time_base``) and older
logs (``null`` for a missing value, read the same) are in docs/logging.md.
"""

from __future__ import annotations

import functools
import json
import math
from typing import Any

from hil.mcapio import topics

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

#: the ``hil.log`` metadata ``schema_version`` of files written with these schemas ("1": the
#: files before it, with ``null`` for missing values and no ``hil.log`` record)
LOG_SCHEMA_VERSION = "2"

NUMBER = {"type": "number"}
INTEGER = {"type": "integer"}
BOOLEAN = {"type": "boolean"}
STRING = {"type": "string"}
NONFINITE_NAME = {"type": "string", "enum": ["nan", "inf", "-inf"]}


def _num(doc: str) -> dict:
    return {**NUMBER, "description": doc}


def _int(doc: str, **bounds: int) -> dict:
    return {**INTEGER, "description": doc, **bounds}


def _bool(doc: str) -> dict:
    return {**BOOLEAN, "description": doc}


def _str(doc: str) -> dict:
    return {**STRING, "description": doc}


def nonfinite_schema(properties: dict[str, dict]) -> dict:
    """The ``nonfinite`` object of a record: one declared string per number field (so a
    viewer shows ``nonfinite.speed_rad_s``), nested paths as further members."""
    numbers = {k: NONFINITE_NAME for k, v in properties.items() if v.get("type") == "number"}
    return {
        "type": "object",
        "description": "fields omitted because they were NaN or +-inf: path -> 'nan'|'inf'|'-inf'",
        "properties": numbers,
        "additionalProperties": NONFINITE_NAME,
    }


def record_schema(title: str, doc: str, properties: dict[str, dict], **extra: Any) -> dict:
    """A topic's object schema; its ``nonfinite`` object names its number fields."""
    props = {**properties, "nonfinite": nonfinite_schema(properties)}
    return {"title": title, "description": doc, "type": "object", "properties": props, **extra}


#: The per-cycle record (docs/design.md, "One control cycle"). Times are CLOCK_MONOTONIC ns
#: (simulated ns in a lockstep run).
CYCLE = record_schema(
    "hil.Cycle",
    "one control cycle of the daemon",
    {
        "seq": _int("deadline index n (SYNC carries seq mod 2^16)", minimum=0),
        "t_deadline_ns": _int("absolute deadline of the cycle, CLOCK_MONOTONIC ns"),
        "t_wake_ns": _int("when the loop woke, CLOCK_MONOTONIC ns"),
        "t_sync_ns": _int("SYNC(n) sent, CLOCK_MONOTONIC ns"),
        "t_encoder_ns": _int("ENCODER(n) received, CLOCK_MONOTONIC ns; omitted when missing"),
        "t_command_ns": _int("COMMAND(n) sent, CLOCK_MONOTONIC ns"),
        "plant_time_s": _num("lockstep: simulated plant time t_n"),
        "count": _int("raw encoder count as received (wraps)"),
        "count_unwrapped": _int("unwrapped encoder count"),
        "rig_time_us": _int("rig clock at sampling (u16, wraps)", minimum=0),
        "encoder_status": _int("ENCODER status bits", minimum=0),
        "position_rad": _num("motor angle from the unwrapped count"),
        "speed_rad_s": _num("measured motor speed"),
        "reference_rad_s": _num("the setpoint profile's value before the offset"),
        "setpoint_rad_s": _num("speed setpoint (offset included)"),
        "error_rad_s": _num("setpoint - speed"),
        "command_raw": _num("controller output before limits"),
        "command_applied": _num("command sent in COMMAND(n) after saturation and rate limit"),
        "command_mode": _int("COMMAND mode: 0 off, 1 torque Nm, 2 voltage", minimum=0),
        "saturated": _bool("the command hit a limit"),
        "drive_saturated": _bool("the rig reported its drive at its limit"),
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
        "state": _str("supervisor state after the cycle"),
    },
    required=["seq"],
)

#: One CAN frame, enough to put it back on a bus.
CAN_FRAME = record_schema(
    "hil.CanFrame",
    "one CAN frame as python-can saw it",
    {
        "timestamp_s": _num(
            "python-can Message.timestamp, s: in a lockstep run simulated time (the cycle's "
            "deadline), otherwise the kernel receive time (socketcan) or the send time"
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
        "direction": {
            "type": "string",
            "enum": ["rx", "tx"],
            "description": "received or sent by this process",
        },
        "channel": _str("python-can channel the frame came from; omitted when unknown"),
        "channel_is_int": _bool("python-can gave the channel as an integer (read back as one)"),
    },
    required=["arbitration_id", "is_extended_id", "dlc", "data", "direction"],
)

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

STATS = record_schema(
    "hil.Stats",
    "1 Hz timing statistics of the loop",
    {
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
        "stale_encoder": _int("ENCODER frames of an earlier cycle, dropped", minimum=0),
        "malformed": _int("rig frames that did not decode", minimum=0),
        "log_dropped": _int("records the log sink dropped so far", minimum=0),
        "bus_load": _num("estimated bus load share 0..1"),
        "final": _bool("the last record of the run"),
    },
)

#: The emulator's true state: plant_emulator/emulator.py's own fields, then the union of
#: every rig model's ``Plant.state()`` keys (plant_emulator/models.py; which appear depends
#: on the model: a bare DC motor has no gear, no backlash). tests/test_foxglove.py checks
#: the list against every model.
PLANT_STATE = record_schema(
    "plant.State",
    "the emulator's true plant state, keyed by seq for merging with /hil/cycle",
    {
        "seq": _int("SYNC seq (deadline index) this state belongs to", minimum=0),
        "tick": _int("SYNCs answered so far", minimum=0),
        "plant_time_s": _num("plant time at the SYNC"),
        "count": _int("encoder count sent in ENCODER(seq)"),
        "input": _num("drive input acting (command units)"),
        "enabled": _bool("the drive is enabled"),
        "watchdog_tripped": _bool("the COMMAND watchdog tripped"),
        "fault": _bool("the rig is in (latched) fault"),
        "booted": _bool("first ENCODER since boot-up"),
        "sync_lost": _bool("SYNC stopped for longer than rig.sync_timeout_s"),
        "drive_saturated": _bool("the drive input is at rig.drive.limit"),
        "time_s": _num("the plant integrator's time"),
        "motor_angle_rad": _num("motor angle"),
        "motor_speed_rad_s": _num("motor speed"),
        "gear_angle_rad": _num("gear angle (three-inertia)"),
        "gear_speed_rad_s": _num("gear speed (three-inertia)"),
        "load_angle_rad": _num("load angle"),
        "load_speed_rad_s": _num("load speed"),
        "backlash_deflection_rad": _num("angle across the backlash coupling"),
        "backlash_contact": _int("backlash region: -1, 0 (in the gap) or 1", minimum=-1, maximum=1),
        "motor_stuck": _bool("Coulomb friction holds the motor"),
        "command": _num("the last command received (command units)"),
        "applied_input": _num("the input the drive applies after lag and limit"),
        "load_torque_nm": _num("load torque on the last inertia (DC motor: input units)"),
    },
    required=["seq"],
)

GENERIC = record_schema("hil.Record", "a record of a topic this module does not know", {})


# --- /hil/config: the config dataclasses' schema, made plain ---------------------------------

#: names of the members of a fixed tuple inside an array (JSON has no tuples, and Foxglove
#: plots no array of arrays): config key path -> member names
CONFIG_PAIRS = {"setpoint.steps": ("t_s", "value")}


def _merge_properties(into: dict, props: dict, where: str) -> None:
    """A tagged union's branches as one object: same field, same type; enums joined."""
    for key, sub in props.items():
        have = into.get(key)
        if have is None:
            into[key] = dict(sub)
        elif have.get("type") != sub.get("type"):
            raise TypeError(f"{where}.{key}: branches disagree on the type")
        elif "enum" in sub:
            have["enum"] = list(dict.fromkeys([*have.get("enum", []), *sub["enum"]]))


def _enum_type(values: list) -> str:
    kinds = {type(v) for v in values}
    for py, name in ((bool, "boolean"), (str, "string"), (int, "integer")):
        if kinds == {py}:
            return name
    if kinds <= {int, float}:
        return "number"
    raise TypeError(f"enum {values!r} mixes types")


def foxglove_plain(schema: dict, where: str = "config") -> dict:
    """``schema`` (hil.json_schema's, draft-07) in the form Foxglove's parser reads: ``X | None``
    as X (None is an omitted key), a tagged union as one object with every branch's fields,
    a typed enum, a fixed tuple as an array of its one item type, pairs in an array as
    objects (:data:`CONFIG_PAIRS`), no ``additionalProperties: false``."""
    out = {k: v for k, v in schema.items() if k not in ("$schema", "anyOf", "oneOf", "items")}
    out.pop("additionalProperties", None)
    out.pop("required", None)
    if "anyOf" in schema:
        options = [s for s in schema["anyOf"] if s.get("type") != "null"]
        if len(options) != 1:
            raise TypeError(f"{where}: a union of {len(options)} types")
        return {**foxglove_plain(options[0], where), **out}
    if "oneOf" in schema:
        merged: dict = {}
        for branch in schema["oneOf"]:
            _merge_properties(merged, branch.get("properties", {}), where)
        return foxglove_plain({**out, "type": "object", "properties": merged}, where)
    if "enum" in schema and "type" not in out:
        out["type"] = _enum_type(schema["enum"])
    if out.get("type") == "object":
        props = schema.get("properties", {})
        out["properties"] = {k: foxglove_plain(v, f"{where}.{k}") for k, v in props.items()}
    if out.get("type") == "array":
        out["items"] = _plain_items(schema.get("items", {}), where)
    return out


def _plain_items(items: dict | list, where: str) -> dict:
    if isinstance(items, list):  # a fixed tuple: one item type
        plain = [foxglove_plain(i, where) for i in items]
        if any(p != plain[0] for p in plain):
            raise TypeError(f"{where}: a tuple of mixed types")
        return plain[0]
    if items.get("type") == "array":  # an array of fixed tuples: of objects, members named
        names = CONFIG_PAIRS.get(where.removeprefix("config."))
        members = items.get("items")
        if names is None or not isinstance(members, list) or len(names) != len(members):
            raise TypeError(f"{where}: an array of arrays needs member names in CONFIG_PAIRS")
        props = {n: foxglove_plain(m, f"{where}.{n}") for n, m in zip(names, members, strict=True)}
        return {"type": "object", "properties": props}
    return foxglove_plain(items, where)


@functools.cache
def config_schema() -> dict:
    """The /hil/config record's schema (made on first use: it imports the config)."""
    from hil.config import ExperimentConfig
    from hil.json_schema import object_schema

    config = foxglove_plain(object_schema(ExperimentConfig))
    config["description"] = "the fully resolved config; a null (no value) is an omitted key"
    return record_schema(
        "hil.Config",
        "the fully resolved experiment config; a new message per accepted change",
        {
            "revision": _int("0 at start, +1 per accepted run-time change", minimum=0),
            "seq": _int("the cycle from which this revision applies", minimum=0),
            "config": config,
            "changed": {"type": "array", "items": STRING, "description": "key paths changed"},
            "source": _str("where the config came from (file, hil ctl)"),
        },
        required=["revision", "config"],
    )


def config_to_log(config: dict, path: str = "") -> dict:
    """A config_to_dict() mapping in its logged form: None values omitted, the pairs of
    :data:`CONFIG_PAIRS` as objects. :func:`config_from_log` is the inverse."""
    out: dict = {}
    for key, value in config.items():
        sub = f"{path}.{key}" if path else str(key)
        if value is None:
            continue
        if isinstance(value, dict):
            value = config_to_log(value, sub)
        elif sub in CONFIG_PAIRS and isinstance(value, list | tuple):
            names = CONFIG_PAIRS[sub]
            value = [dict(zip(names, item, strict=True)) for item in value]
        out[key] = value
    return out


def config_from_log(config: dict) -> dict:
    """A logged /hil/config ``config`` (this version's or an older file's) as the mapping
    ``hil.config`` loads: the pairs back to lists, every omitted key that may be None as None
    (the record is the fully resolved config, so a missing key is a null, not a default)."""
    from hil.config import ExperimentConfig
    from hil.json_schema import object_schema

    return _restore(config, object_schema(ExperimentConfig), "")


def _restore(value: Any, schema: dict, path: str) -> Any:
    if "anyOf" in schema:
        options = [s for s in schema["anyOf"] if s.get("type") != "null"]
        return value if value is None else _restore(value, options[0], path)
    if "oneOf" in schema and isinstance(value, dict):  # the branch the record's type names
        tag = value.get("type")
        for branch in schema["oneOf"]:
            if tag in branch.get("properties", {}).get("type", {}).get("enum", ()):
                return _restore(value, branch, path)
        return value
    if isinstance(value, dict) and "properties" in schema:
        out = dict(value)
        for key, sub in schema["properties"].items():
            here = f"{path}.{key}" if path else key
            if key in out:
                out[key] = _restore(out[key], sub, here)
            elif any(s.get("type") == "null" for s in sub.get("anyOf", ())):
                out[key] = None
        return out
    if path in CONFIG_PAIRS and isinstance(value, list):
        names = CONFIG_PAIRS[path]
        return [[i[n] for n in names] if isinstance(i, dict) else i for i in value]
    return value


_STATIC_SCHEMAS: dict[str, dict] = {
    topics.CYCLE: CYCLE,
    topics.CAN_RX: CAN_FRAME,
    topics.CAN_TX: CAN_FRAME,
    topics.EVENTS: FOXGLOVE_LOG,
    topics.STATS: STATS,
    topics.PLANT_STATE: PLANT_STATE,
}


def topic_schemas() -> dict[str, dict]:
    """topic -> JSON Schema, every topic of :data:`hil.mcapio.topics.TOPICS`."""
    return {**_STATIC_SCHEMAS, topics.CONFIG: config_schema()}


def __getattr__(name: str) -> Any:
    if name == "TOPIC_SCHEMAS":  # the config's part imports hil.config: only on use
        return topic_schemas()
    if name == "CONFIG":
        return config_schema()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def schema_for(topic: str) -> dict:
    """The topic's schema; an unknown topic gets a permissive object schema."""
    if topic == topics.CONFIG:
        return config_schema()
    return _STATIC_SCHEMAS.get(topic, GENERIC)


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


_OMIT = object()


def _sanitise(value: Any, path: str, found: dict[str, str]) -> Any:
    """NaN/inf named in ``found`` and omitted from objects (``null`` in a list)."""
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        found[path] = _nonfinite_name(value)
        return _OMIT
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            clean = _sanitise(v, f"{path}.{k}" if path else str(k), found)
            if clean is not _OMIT:
                out[k] = clean
        return out
    if isinstance(value, list | tuple):
        items = (_sanitise(v, f"{path}[{i}]", found) for i, v in enumerate(value))
        return [None if v is _OMIT else v for v in items]
    return value


def _without_nones(record: dict) -> dict:
    """The record without its top-level None values (a missing value is an omitted field)."""
    return {k: v for k, v in record.items() if v is not None}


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
#: key -> its ``"key":null`` member as orjson writes it: after a comma, before one, alone
_NULL_MEMBERS: dict[str, tuple[bytes, bytes, bytes]] = {}


def _nulls_are_nones(n: int, record: dict) -> bool:
    """True when the ``n`` ``null`` tokens in orjson's output are ``record``'s top-level None
    values: each gives exactly one, so equal counts leave no room for a NaN/inf, a nested
    None or "null" inside a string (those take the exact path). The keys are then in
    ``_none_keys``."""
    global _none_keys
    guess = _none_keys
    if n == len(guess):
        for key in guess:
            if record.get(key, _MISSING) is not None:
                break
        else:
            return True
    keys = tuple(k for k, v in record.items() if v is None)
    if len(keys) != n or not all(isinstance(k, str) for k in keys):
        return False
    _none_keys = keys
    return True


def _drop_null_members(data: bytes, keys: tuple[str, ...]) -> bytes | None:
    """orjson's output without the top-level ``"key":null`` members of ``keys``: each occurs
    once and nowhere else, since every ``null`` in ``data`` is one of them
    (:func:`_nulls_are_nones`) and a key's quotes would be escaped inside a string."""
    for key in keys:
        forms = _NULL_MEMBERS.get(key)
        if forms is None:
            member = _ORJSON(key) + b":null"
            forms = _NULL_MEMBERS[key] = (b"," + member, member + b",", member)
        for form in forms:  # one C call each; the first fits every member but the first
            cut = data.replace(form, b"", 1)
            if len(cut) != len(data):
                data = cut
                break
        else:
            return None
    return data


def _numpy_encode(record: dict) -> bytes | None:
    """orjson with numpy scalars and arrays (the option costs 0.2 us a call: only on need)."""
    try:
        return _ORJSON(record, None, _OPT_NUMPY)
    except TypeError:
        return None


def encode(record: dict) -> bytes:
    """Record -> compact UTF-8 JSON; a top-level None is omitted, so is a NaN/inf (named in
    ``nonfinite``; in a list it stays in place as ``null``).

    Fast path: orjson, which writes None and NaN/inf as a bare ``null``. Its output is kept
    only when it holds no more ``null`` tokens than the record has top-level None values
    (:func:`_nulls_are_nones`), whose members are then cut out of the bytes; otherwise, and
    for types orjson refuses (bytes, integers beyond 64 bits, non-str keys), the exact
    stdlib path below. numpy scalars and arrays are orjson's too (a controller's
    numpy.float64 costs ~1.4 us there, ~20 us on the stdlib path); a numpy.float32 is
    written as its shortest float32 digits.
    """
    if _ORJSON is not None:  # inline, not a helper: a call costs ~0.1 us here
        try:
            data = _ORJSON(record)
        except TypeError:
            data = _numpy_encode(record)
        # count, not `in`: the faster scan here (0.8 against 1.4 us for a 700-byte record)
        if data is not None:
            if not (n := data.count(b"null")):
                return data
            if _nulls_are_nones(n, record):
                cut = _drop_null_members(data, _none_keys)
                if cut is not None:
                    return cut
    plain = _without_nones(record)
    try:
        return _ENCODE(plain).encode()
    except (ValueError, TypeError):
        pass
    found: dict[str, str] = {}
    clean = _sanitise(_to_plain(plain), "", found)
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
