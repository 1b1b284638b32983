"""The log's JSON Schemas through the ``jsonschema`` package, not the project's own checker.

- every topic schema of ``hil.mcapio.schemas.TOPIC_SCHEMAS`` is a valid schema of the draft
  it declares (none declares ``$schema``: Draft 2020-12, what ``jsonschema`` assumes);
- every message of a fresh ``hil sim`` log validates against its channel's schema as stored
  in that MCAP file;
- every topic schema is Foxglove-plain (the rule tests/test_foxglove.py checks with Foxglove's
  own parser under node, read here for a machine without node);
- /hil/events against Foxglove's own ``foxglove.Log`` (tests/data/foxglove_Log.json, vendored
  from ``@foxglove/schemas`` 2.1.0, see tests/data/README.md): our events validate, and our
  schema's fields, types and level values are Foxglove's.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from pathlib import Path

import jsonschema
import pytest
from jsonschema import Draft202012Validator
from jsonschema.validators import validator_for

from hil.cli import main
from hil.mcapio import EVENTS, TOPICS, LogReader, schemas

DATA = Path(__file__).resolve().parent / "data"


def upstream_log() -> dict:
    return json.loads((DATA / "foxglove_Log.json").read_text(encoding="utf-8"))


def validator(schema: dict) -> jsonschema.protocols.Validator:
    cls = validator_for(schema, default=Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


@pytest.mark.parametrize("topic", sorted(schemas.TOPIC_SCHEMAS))
def test_topic_schema_is_a_valid_json_schema(topic: str) -> None:
    schema = schemas.TOPIC_SCHEMAS[topic]
    validator_for(schema, default=Draft202012Validator).check_schema(schema)
    assert schema["type"] == "object" and schema["title"]


def test_fallback_and_upstream_schemas_are_valid() -> None:
    Draft202012Validator.check_schema(schemas.GENERIC)
    upstream = upstream_log()
    validator_for(upstream, default=Draft202012Validator).check_schema(upstream)
    assert upstream["title"] == "foxglove.Log"


@pytest.fixture(scope="module")
def sim_log() -> dict[str, list[tuple[dict, dict]]]:
    """A 1 s `hil sim` of the default config, logged: topic -> [(raw JSON, stored schema)]."""
    with tempfile.TemporaryDirectory(prefix="hil_schemas_") as d:
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert main(["sim", "--duration", "1", "--json", "-q", "--log-dir", d]) in (0, None)
        summary = json.loads(out.getvalue())
        reader = LogReader(summary["log"])
        assert reader.complete
        channels = reader.channels()
        by_topic: dict[str, list[tuple[dict, dict]]] = {}
        for m in reader.messages():
            name, stored = channels[m.topic]
            assert name == m.schema_name == stored["title"], (m.topic, name)
            by_topic.setdefault(m.topic, []).append((json.loads(m.data), stored))
    return by_topic


def test_every_message_of_a_sim_log_validates_against_its_stored_schema(
    sim_log: dict[str, list[tuple[dict, dict]]],
) -> None:
    assert set(sim_log) == set(TOPICS), set(TOPICS) ^ set(sim_log)
    failures = []
    for topic, messages in sim_log.items():
        stored = messages[0][1]
        assert stored == schemas.TOPIC_SCHEMAS[topic], topic
        v = validator(stored)
        for i, (raw, _) in enumerate(messages):
            for err in v.iter_errors(raw):
                failures.append(
                    f"{topic}[{i}] {'/'.join(map(str, err.absolute_path))}: {err.message}"
                )
    assert not failures, f"{len(failures)} invalid:\n" + "\n".join(failures[:20])


def test_sim_log_events_validate_against_foxglove_log(
    sim_log: dict[str, list[tuple[dict, dict]]],
) -> None:
    v = validator(upstream_log())
    events = [raw for raw, _ in sim_log[EVENTS]]
    assert events
    for e in events:
        assert not list(v.iter_errors(e)), (e, [x.message for x in v.iter_errors(e)])
    # and the writer's every level, a file and a line
    for level in schemas.LOG_LEVELS:
        v.validate(schemas.event(level, "m", name="hil.test", file="x.py", line=3))


def _shape(schema: dict) -> dict:
    """What a reader relies on: per field its type, bounds, constants and sub-fields."""
    out = {}
    for key, sub in schema.get("properties", {}).items():
        out[key] = {k: sub[k] for k in ("type", "minimum", "maximum", "const", "enum") if k in sub}
        if "properties" in sub:
            out[key]["properties"] = _shape(sub)
        if "oneOf" in sub:
            out[key]["oneOf"] = sorted((o.get("title"), o.get("const")) for o in sub["oneOf"])
    return out


def events_schema_diff() -> list[str]:
    """Field-by-field differences of our /hil/events schema from upstream foxglove.Log."""
    ours, theirs = schemas.TOPIC_SCHEMAS[EVENTS], upstream_log()
    diff = []
    for key in ("title", "type"):
        if ours.get(key) != theirs.get(key):
            diff.append(f"{key}: ours {ours.get(key)!r}, foxglove {theirs.get(key)!r}")
    a, b = _shape(ours), _shape(theirs)
    for field in sorted(set(a) | set(b)):
        if a.get(field) != b.get(field):
            diff.append(f"{field}: ours {a.get(field)}, foxglove {b.get(field)}")
    ra, rb = ours.get("required", []), theirs.get("required", [])
    if sorted(ra) != sorted(rb):
        diff.append(f"required: ours {ra}, foxglove {rb}")
    return diff


def test_events_schema_has_foxglove_logs_fields_and_types() -> None:
    """Same title, fields, types, bounds and level constants; our schema demands no field
    Foxglove does not, so every valid foxglove.Log is a valid /hil/events record."""
    ours, theirs = schemas.TOPIC_SCHEMAS[EVENTS], upstream_log()
    assert not [d for d in events_schema_diff() if not d.startswith("required:")]
    assert set(ours.get("required", [])) <= set(theirs.get("required", []))


@pytest.mark.xfail(
    strict=True,
    reason=(
        "hil/mcapio/schemas.py FOXGLOVE_LOG has no `required` list (it matches @foxglove/schemas "
        "1.6.0's Log.json); foxglove.Log 2.1.0 requires timestamp, level, message, name, file, "
        "line. Every event the writer makes carries all six, so logs validate either way."
    ),
)
def test_events_schema_requires_what_foxglove_log_requires() -> None:
    assert events_schema_diff() == []


def foxglove_plain_problems(schema: dict, where: str) -> list[str]:
    """What Foxglove's parser refuses (tests/test_foxglove.py runs the parser itself; this is
    the same rule read here, for a machine without node): a type array, an object without
    ``properties``, an enum or a field without a ``type`` (a oneOf of number constants, the
    foxglove.Log level, is the parser's one exception), an array of arrays."""
    if "oneOf" in schema:
        ok = all(isinstance(o.get("const"), int | float) for o in schema["oneOf"])
        return [] if ok else [f"{where}: oneOf of non-number constants"]
    kind = schema.get("type")
    if not isinstance(kind, str):
        return [f"{where}: type {kind!r}"]
    if kind == "object":
        if not isinstance(schema.get("properties"), dict):
            return [f"{where}: an object without properties"]
        return [
            p
            for key, sub in schema["properties"].items()
            for p in foxglove_plain_problems(sub, f"{where}.{key}")
        ]
    if kind == "array":
        items = schema.get("items", {})
        if not isinstance(items, dict) or items.get("type") == "array":
            return [f"{where}: array items {items!r}"]
        return foxglove_plain_problems(items, f"{where}[]")
    return []


@pytest.mark.parametrize("topic", sorted(schemas.TOPIC_SCHEMAS))
def test_every_topic_schema_is_foxglove_plain(topic: str) -> None:
    assert foxglove_plain_problems(schemas.TOPIC_SCHEMAS[topic], topic) == []
    assert foxglove_plain_problems(schemas.GENERIC, "generic") == []


def test_an_old_record_with_nulls_reads_as_before() -> None:
    """Schema version 1 wrote null for a missing or non-finite value: decode still restores
    the NaN/inf it names, and a null stays None (``rec.get(key)`` is None either way)."""
    old = b'{"seq":3,"t_encoder_ns":null,"speed_rad_s":null,"nonfinite":{"speed_rad_s":"-inf"}}'
    rec = schemas.decode(old)
    assert rec == {"seq": 3, "t_encoder_ns": None, "speed_rad_s": -float("inf")}
    new = schemas.decode(
        schemas.encode({"seq": 3, "t_encoder_ns": None, "speed_rad_s": -float("inf")})
    )
    assert new == {"seq": 3, "speed_rad_s": -float("inf")}
    assert all(rec.get(k) == new.get(k) for k in ("seq", "t_encoder_ns", "speed_rad_s"))
