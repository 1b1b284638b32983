"""The logs open in Foxglove: its own JSON-schema parser, run under node, on three kinds of log.

``parseJsonSchema`` of @foxglove/studio-base 1.48.0 (tests/foxglove_parser.py: the pinned
tarball, its sha512 checked) reads the schema of every channel of a fresh ``hil sim`` log, of a
lockstep ``hil run`` log against ``hil emulate --lockstep`` on a virtual bus (both in this
process), and of that emulator's ``--state-log``. No topic may be rejected, every schema field
must come out of it (numbers as ``float64``, the primitive a Plot panel draws), and every
message, decoded as Foxglove decodes it, must carry a number wherever a number is declared.
Every message also validates against its channel's schema with ``jsonschema`` (an independent
validator) and declares no field its schema does not. The file's ``hil.log`` metadata states
its schema version and one time base, and the frames' and events' timestamps follow it.

The files themselves open in ``@mcap/core``, the MCAP reader Foxglove Studio reads them with
(tests/mcap_js_reader.py: the packages pinned by a package-lock.json), indexed (summary CRC,
chunk indexes) and as a stream (every chunk's CRC), with the same messages per topic as the
``mcap`` Python library reads; a log cut short and put through ``hil log recover`` too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import threading
import time
import uuid
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator
from jsonschema.validators import validator_for

from hil.cli import main
from hil.config import CONFIG_DIR, DEFAULT_CONFIG, ExperimentConfig, config_to_dict, load_config
from hil.mcapio import CAN_RX, CAN_TX, CONFIG, EVENTS, PLANT_STATE, LogReader, schemas
from hil.mcapio.meta import LOG_RECORD, log_info
from hil.schema import from_mapping
from plant_emulator.models import make_plant
from tests import foxglove_parser, mcap_js_reader
from tests.stall_tolerant import stall_tolerant, write_config

#: the parser's field type for each JSON Schema scalar type
PRIMITIVES = {"number": "float64", "integer": "float64", "boolean": "bool", "string": "string"}


@pytest.fixture(scope="module")
def parser_ready() -> None:
    try:
        foxglove_parser.parser_source()
    except foxglove_parser.ParserUnavailable as exc:
        pytest.skip(str(exc))


def _quiet_main(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) in (0, None), argv
    return out.getvalue()


def _only_log(folder: Path) -> Path:
    (path,) = folder.glob("*.mcap")
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """kind -> log: a `hil sim` log, a lockstep `hil run` log and its emulator's state log."""
    root = tmp_path_factory.mktemp("foxglove_logs")
    summary = json.loads(
        _quiet_main(["sim", "--duration", "1", "--json", "-q", "--log-dir", str(root / "sim")])
    )
    run_log, state_log = _run_against_emulator(root)
    return {"hil sim": Path(summary["log"]), "hil run": run_log, "hil emulate": state_log}


def _run_against_emulator(root: Path) -> tuple[Path, Path]:
    chan = f"fox-{uuid.uuid4().hex}"
    bus = ["-i", "virtual", "-c", chan]
    env = {"XDG_STATE_HOME": str(root / "state"), "XDG_RUNTIME_DIR": str(root / "run")}
    (root / "run").mkdir()
    status: list[int] = []
    emulate = ["emulate", str(DEFAULT_CONFIG), *bus, "--lockstep", "--duration", "8", "-q"]
    emulate += ["--state-log", str(root / "state_log"), "--boot-file", str(root / "boot")]
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        th = threading.Thread(target=lambda: status.append(main(emulate)), daemon=True)
        th.start()
        try:
            run = ["run", str(DEFAULT_CONFIG), *bus, "--lockstep", "--duration", "0.5", "--arm"]
            _quiet_main([*run, "--json", "-q", "--log-dir", str(root / "run_log")])
        finally:
            th.join(30)
    assert status == [0]
    return _only_log(root / "run_log"), _only_log(root / "state_log")


def _channels(path: Path) -> dict[str, dict]:
    """topic -> {name, schema (as stored in the file), messages (raw JSON text)}."""
    reader = LogReader(path)
    out = {t: {"name": n, "schema": s, "messages": []} for t, (n, s) in reader.channels().items()}
    for m in reader.messages():
        out[m.topic]["messages"].append(bytes(m.data).decode())
    return out


@pytest.fixture(scope="module")
def parsed(parser_ready, logs: dict[str, Path]) -> dict[str, tuple[dict, dict]]:
    """kind -> (channels, the parser's answer per topic)."""
    out = {}
    for kind, path in logs.items():
        channels = _channels(path)
        out[kind] = (channels, foxglove_parser.parse(channels))
    return out


def _field_problems(schema: dict, datatypes: dict, type_name: str, where: str) -> list[str]:
    """Schema fields the parser dropped or typed as something a Plot panel cannot draw."""
    got = {d["name"]: d for d in datatypes.get(type_name, []) if not d.get("isConstant")}
    problems = []
    for key, sub in schema.get("properties", {}).items():
        d, here = got.get(key), f"{where}.{key}"
        if d is None:
            problems.append(f"{here}: not among the parser's fields")
        elif sub.get("type") == "object":
            problems += _field_problems(sub, datatypes, d["type"], here)
        elif sub.get("type") == "array":
            item = sub["items"]
            if item.get("type") == "object":
                problems += _field_problems(item, datatypes, d["type"], here)
            elif d["type"] != PRIMITIVES[item["type"]] or not d.get("isArray"):
                problems.append(f"{here}: array of {d['type']}")
        elif "oneOf" in sub:  # foxglove.Log's level: constants and a uint32
            if d["type"] != "uint32":
                problems.append(f"{here}: {d['type']}")
        elif d["type"] != PRIMITIVES[sub["type"]] or d.get("isArray") or d.get("isComplex"):
            problems.append(f"{here}: {sub['type']} came out as {d}")
    return problems


def _value_problems(value: object, schema: dict, where: str) -> list[str]:
    """Declared numbers that are not numbers in the decoded message, undeclared fields."""
    if schema.get("type") == "object" and isinstance(value, dict):
        props, extra = schema.get("properties", {}), schema.get("additionalProperties")
        out = []
        for key, v in value.items():
            if key in props:
                out += _value_problems(v, props[key], f"{where}.{key}")
            elif not isinstance(extra, dict):
                out.append(f"{where}.{key}: not declared")
        return out
    if schema.get("type") == "array" and isinstance(value, list):
        return [
            p
            for i, v in enumerate(value)
            for p in _value_problems(v, schema["items"], f"{where}[{i}]")
        ]
    if schema.get("type") in ("number", "integer") and not (
        isinstance(value, int | float) and not isinstance(value, bool)
    ):
        return [f"{where}: {value!r} is not a number"]
    return []


@pytest.mark.parametrize("kind", ["hil sim", "hil run", "hil emulate"])
def test_every_topic_loads_in_foxglove_and_every_number_plots(parsed, kind: str) -> None:
    channels, answer = parsed[kind]
    want = {"hil emulate": {PLANT_STATE}}.get(kind, set(schemas.topic_schemas()) - {PLANT_STATE})
    if kind == "hil sim":
        want.add(PLANT_STATE)  # the in-process emulator's state is in the same file
    assert set(channels) == want
    rejected = {t: a["error"] for t, a in answer.items() if "error" in a}
    assert not rejected, rejected
    problems = []
    for topic, channel in channels.items():
        datatypes = answer[topic]["datatypes"]
        problems += _field_problems(channel["schema"], datatypes, channel["name"], topic)
        assert len(answer[topic]["decoded"]) == len(channel["messages"]) > 0, topic
        for i, msg in enumerate(answer[topic]["decoded"]):
            problems += _value_problems(msg, channel["schema"], f"{topic}[{i}]")
    assert not problems, f"{len(problems)}:\n" + "\n".join(problems[:30])


@pytest.mark.parametrize("kind", ["hil sim", "hil run", "hil emulate"])
def test_every_message_validates_against_its_channels_schema(parsed, kind: str) -> None:
    channels, _ = parsed[kind]
    failures = []
    for topic, channel in channels.items():
        cls = validator_for(channel["schema"], default=Draft202012Validator)
        cls.check_schema(channel["schema"])
        v = cls(channel["schema"])
        for i, text in enumerate(channel["messages"]):
            failures += [
                f"{topic}[{i}] {list(e.absolute_path)}: {e.message}"
                for e in v.iter_errors(json.loads(text))
            ]
    assert not failures, f"{len(failures)}:\n" + "\n".join(failures[:20])


def test_the_parser_rejects_what_the_old_schemas_had(parser_ready) -> None:
    """The parser is strict where the issue says: a type array, an object without properties,
    an enum without a type (so the acceptance above means something)."""
    bad = {
        "type array": {"t": {"type": ["integer", "null"]}},
        "bare object": {"config": {"type": "object"}},
        "untyped enum": {"direction": {"enum": ["rx", "tx"]}},
    }
    channels = {
        k: {"name": "x.Bad", "schema": {"type": "object", "properties": p}, "messages": []}
        for k, p in bad.items()
    }
    answer = foxglove_parser.parse(channels)
    assert all("error" in answer[k] for k in bad), answer


@pytest.mark.parametrize("kind", ["hil sim", "hil run", "hil emulate"])
def test_one_time_base_per_file_stated_in_its_metadata(logs: dict[str, Path], kind: str) -> None:
    reader = LogReader(logs[kind])
    meta = reader.metadata()
    assert meta[LOG_RECORD] == {
        "schema_version": schemas.LOG_SCHEMA_VERSION,
        "time_base": "simulated",
    }
    assert log_info(meta) == (schemas.LOG_SCHEMA_VERSION, "simulated")
    # simulated ns from 0: within the run (1 s and 0.5 s here), nowhere near an epoch time
    assert min(m.log_time_ns for m in reader.messages()) >= 0
    assert max(m.log_time_ns for m in reader.messages()) <= 2 * 10**9
    for m in reader.messages():
        rec = json.loads(m.data)
        if m.topic in (CAN_RX, CAN_TX):
            assert round(rec["timestamp_s"] * 1e9) == m.log_time_ns, (m.topic, rec)
        elif m.topic == EVENTS:
            ts = rec["timestamp"]
            assert ts["sec"] * 10**9 + ts["nsec"] == m.log_time_ns, rec


def test_a_wall_clock_file_says_so_and_an_old_file_is_read_as_version_1() -> None:
    assert log_info({"run": {"role": "hil sim"}}) == ("1", "simulated")
    assert log_info({"run": {"role": "hil run"}}) == ("1", "wall")
    assert log_info({"run": {"role": "plant_emulator", "plant_clock": "lockstep"}}) == (
        "1",
        "simulated",
    )
    assert log_info({LOG_RECORD: {"schema_version": "2", "time_base": "wall"}}) == ("2", "wall")


@pytest.mark.parametrize("kind", ["hil sim", "hil run"])
def test_revision_0_applies_from_seq_0_and_reads_back_as_the_config(logs, kind: str) -> None:
    (rec,) = LogReader(logs[kind]).records(CONFIG)
    assert rec["revision"] == 0 and rec["seq"] == 0
    want = config_to_dict(load_config(DEFAULT_CONFIG))
    assert schemas.config_from_log(rec["config"]) == want
    assert (
        config_to_dict(from_mapping(ExperimentConfig, schemas.config_from_log(rec["config"])))
        == want
    )


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_config_round_trips_through_its_logged_form(path: Path) -> None:
    """None is an omitted key and the setpoint pairs are objects in the log; the inverse gives
    the config back (a missing key that may be None is None, not the field's default)."""
    want = config_to_dict(load_config(path))
    logged = schemas.config_to_log(want)
    assert "null" not in json.dumps(logged)
    assert schemas.config_from_log(logged) == want
    assert schemas.config_from_log(json.loads(json.dumps(want))) == want  # an old file's form
    v = Draft202012Validator(schemas.config_schema()["properties"]["config"])
    assert not [e.message for e in v.iter_errors(logged)]


def _plants() -> list:
    """Every shipped rig, and each with Coulomb friction and a drive lag (more state keys)."""
    plants = []
    for path in sorted(CONFIG_DIR.glob("*.yaml")):
        cfg = load_config(path)
        plants.append(make_plant(cfg.rig, cfg.encoder))
        model = cfg.rig.model
        if hasattr(model, "coulomb_nm"):
            model = dataclasses.replace(model, coulomb_nm=0.01)
        rig = dataclasses.replace(
            cfg.rig, model=model, drive=dataclasses.replace(cfg.rig.drive, lag_s=0.002)
        )
        plants.append(make_plant(rig, cfg.encoder))
    return plants


def test_plant_state_declares_every_models_keys_and_the_emulators(logs) -> None:
    """plant.State = the union of every model's state() keys + what the emulator adds."""
    model_keys = set().union(*(p.state() for p in _plants()))
    cfg = load_config(DEFAULT_CONFIG)
    sim_plant = set(make_plant(cfg.rig, cfg.encoder).state())
    seen = set().union(*(r.keys() for r in LogReader(logs["hil sim"]).records(PLANT_STATE)))
    declared = set(schemas.PLANT_STATE["properties"]) - {"nonfinite"}
    assert declared == model_keys | (seen - sim_plant)


def test_a_wall_clock_sim_is_wall_clock_throughout(tmp_path: Path, monkeypatch) -> None:
    """`hil sim --wall-clock`: every log time, frame and event timestamp is the epoch clock,
    within the run (the plant state and revision 0 too, not simulated time from 0)."""
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    config = write_config(stall_tolerant(), tmp_path / "wall.yaml")  # a loaded machine's stalls
    t0 = time.time_ns()
    argv = ["sim", str(config), "--wall-clock", "--duration", "0.3", "--json", "-q"]
    summary = json.loads(_quiet_main([*argv, "--log-dir", str(tmp_path / "logs")]))
    t1 = time.time_ns()
    reader = LogReader(summary["log"])
    assert log_info(reader.metadata()) == (schemas.LOG_SCHEMA_VERSION, "wall")
    topics_seen = set()
    for m in reader.messages():
        topics_seen.add(m.topic)
        assert t0 <= m.log_time_ns <= t1, (m.topic, m.log_time_ns)
        rec = json.loads(m.data)
        if m.topic in (CAN_RX, CAN_TX):
            assert t0 <= rec["timestamp_s"] * 1e9 <= t1, rec
        elif m.topic == EVENTS:
            assert t0 <= rec["timestamp"]["sec"] * 10**9 + rec["timestamp"]["nsec"] <= t1, rec
    assert {CONFIG, PLANT_STATE, CAN_RX, CAN_TX, EVENTS} <= topics_seen


def test_an_omitted_none_comes_back_as_none_not_as_the_fields_default() -> None:
    """controller.memory_length (full memory) and operation.rig_heartbeat_timeout_s (off) have
    non-None defaults: their logged None (an omitted key) must not read back as those."""
    want = config_to_dict(load_config(DEFAULT_CONFIG))
    want["controller"]["memory_length"] = None
    want["operation"]["rig_heartbeat_timeout_s"] = None
    cfg = from_mapping(ExperimentConfig, schemas.config_from_log(schemas.config_to_log(want)))
    assert cfg.controller.memory_length is None and cfg.operation.rig_heartbeat_timeout_s is None
    assert config_to_dict(cfg) == want


@pytest.fixture(scope="module")
def js_reader_ready() -> None:
    try:
        mcap_js_reader.installed()
    except mcap_js_reader.ReaderUnavailable as exc:
        pytest.skip(str(exc))


def _topic_counts(path: Path) -> dict[str, int]:
    """Messages per topic, read by the ``mcap`` Python library (not the project's reader)."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with path.open("rb") as f:
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def _chunk_count(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return len(summary.chunk_indexes)


@pytest.mark.parametrize("kind", ["hil sim", "hil run", "hil emulate"])
def test_every_log_opens_in_foxglove_s_mcap_reader(
    js_reader_ready, logs: dict[str, Path], kind: str
) -> None:
    (got,) = mcap_js_reader.read([logs[kind]])
    want = _topic_counts(logs[kind])
    assert "error" not in got["indexed"], got["indexed"]
    assert got["indexed"]["topics"] == want
    assert got["indexed"]["statistics_messages"] == sum(want.values())
    chunks = _chunk_count(logs[kind])
    assert got["indexed"]["chunks"] == got["indexed"]["statistics_chunks"] == chunks
    assert got["stream"] == {"topics": want, "done": True}


def test_a_log_cut_short_and_recovered_opens_in_foxglove_s_mcap_reader(
    js_reader_ready, logs: dict[str, Path], tmp_path: Path
) -> None:
    from hil.mcapio import reader

    data = logs["hil sim"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    out = tmp_path / "cut.recovered.mcap"
    reader.recover(cut, out)
    want = _topic_counts(out)
    assert 0 < sum(want.values()) < sum(_topic_counts(logs["hil sim"]).values())
    (got,) = mcap_js_reader.read([out])
    assert "error" not in got["indexed"], got["indexed"]
    assert got["indexed"]["topics"] == want
    assert got["stream"] == {"topics": want, "done": True}


def test_foxglove_s_reader_checks_the_summary_crc(
    js_reader_ready, logs: dict[str, Path], tmp_path: Path
) -> None:
    """The check above means something only if the reader checks: a wrong CRC in the footer
    (the 4 bytes before the closing magic) is refused."""
    data = bytearray(logs["hil sim"].read_bytes())
    data[-9] ^= 0xFF
    bad = tmp_path / "bad_crc.mcap"
    bad.write_bytes(bytes(data))
    (got,) = mcap_js_reader.read([bad])
    assert "summary CRC" in got["indexed"].get("error", ""), got["indexed"]
