"""Fuzzing the config loader: random YAML documents, mutations of every shipped config,
random bytes, deep nesting and alias bombs through ``hil.config.load_config``.

The property: a ConfigError naming a key path, the value and what is allowed, on one short
line; or a config that passes its own bounds, checked here by an independent walk of the
dataclass fields (their type hints and ``field(metadata=...)``), which also checks that the
resolved config round-trips. A few documents go through the real CLI (`hil config check`):
status 0 or 2, never a traceback.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import subprocess
import sys
import types
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from hil.config import CONFIG_DIR, ExperimentConfig, config_to_dict, load_config, parse_config
from hil.schema import MAX_STRING, ConfigError, reference_rows
from tests.fuzz_settings import fuzz

SHIPPED = sorted(CONFIG_DIR.glob("*.yaml"))
SHIPPED_TEXT = {p.name: p.read_text() for p in SHIPPED}
SHIPPED_DATA = {name: yaml.safe_load(text) for name, text in SHIPPED_TEXT.items()}
#: every key path of the schema, tagged-union segments dropped ("controller.kp")
SCHEMA_PATHS = sorted(
    {re.sub(r"\[type=[^]]*\]", "", row[0]) for row in reference_rows(ExperimentConfig)}
)
KEY_NAMES = sorted({p.rsplit(".", 1)[-1] for p in SCHEMA_PATHS})
#: an error message: file, key path, value (cut to 80 characters), what is allowed
MAX_MESSAGE = 1000


# --- the oracle: a config that passes its own bounds --------------------------------------


def _conforms(tp: Any, value: Any, meta: dict, path: str) -> None:
    """Assert ``value`` is of type ``tp`` and within ``meta``'s bounds (written from the
    metadata keys documented in hil/schema.py, not from its code)."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        errors = []
        for option in get_args(tp):
            try:
                _conforms(option, value, meta, path)
                return
            except AssertionError as exc:
                errors.append(str(exc))
        raise AssertionError(f"{path}: {value!r} fits no option of {tp}: {errors}")
    if tp is type(None):
        assert value is None, (path, value)
    elif origin is Literal:
        assert any(value == a and type(value) is type(a) for a in get_args(tp)), (path, value)
    elif origin is tuple:
        assert isinstance(value, tuple), (path, value)
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            assert len(value) <= meta.get("max_items", math.inf), (path, len(value))
            args = (args[0],) * len(value)
        assert len(value) == len(args), (path, value)
        for i, (a, v) in enumerate(zip(args, value, strict=True)):
            _conforms(a, v, {}, f"{path}[{i}]")
    elif dataclasses.is_dataclass(tp):
        assert type(value) is tp, (path, value)
        _section_conforms(value, path)
    elif tp is bool:
        assert type(value) is bool, (path, value)
    elif tp in (int, float):
        assert type(value) is tp, (path, value, tp)
        assert math.isfinite(value), (path, value)
        for key, ok in (
            ("gt", value > meta.get("gt", -math.inf)),
            ("ge", value >= meta.get("ge", -math.inf)),
            ("lt", value < meta.get("lt", math.inf)),
            ("le", value <= meta.get("le", math.inf)),
        ):
            assert ok, (path, value, key, meta.get(key))
    elif tp is str:
        assert type(value) is str, (path, value)
        assert len(value) <= meta.get("max_length", MAX_STRING), (path, len(value))
        if "pattern" in meta:
            assert re.fullmatch(meta["pattern"], value), (path, value)
    else:
        raise AssertionError(f"{path}: the oracle does not know {tp!r}")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _section_conforms(obj: Any, path: str = "") -> None:
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        sub = f"{path}.{f.name}" if path else f.name
        _conforms(hints[f.name], getattr(obj, f.name), dict(f.metadata), sub)


def _check_outcome(load) -> ExperimentConfig | ConfigError:
    """Run ``load()``: a ConfigError of the documented shape, or a config within its bounds."""
    try:
        cfg = load()
    except ConfigError as exc:
        text = str(exc)
        assert isinstance(exc.key_path, str) and isinstance(exc.allowed, str)
        assert exc.allowed.strip(), text
        assert "\n" not in text and len(text) <= MAX_MESSAGE, text[:2000]
        assert (exc.key_path or "<top level>") in text, text
        return exc
    assert isinstance(cfg, ExperimentConfig)
    _section_conforms(cfg)
    assert parse_config(config_to_dict(cfg)) == cfg  # the resolved config loads again
    return cfg


# --- strategies ------------------------------------------------------------------------------

HOSTILE = st.one_of(
    st.sampled_from(
        [
            None,
            True,
            False,
            "",
            0,
            -1,
            1,
            2**31,
            2**64,
            10**400,
            -(10**400),
            1e308,
            -1e308,
            5e-324,
            math.nan,
            math.inf,
            -math.inf,
            "nan",
            ".inf",
            "1e3",
            "x" * 5000,
            [],
            {},
            [1, 2, 3],
            {"fuzz": 1},
            [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[0]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]],
        ]
    ),
    st.integers(),
    st.floats(),
    st.text(max_size=30),
    st.lists(st.floats(allow_nan=True), max_size=4),
)

KEYS = st.one_of(st.sampled_from(KEY_NAMES), st.text(min_size=1, max_size=12))

DOCUMENTS = st.recursive(
    HOSTILE,
    lambda children: st.one_of(
        st.lists(children, max_size=5), st.dictionaries(KEYS, children, max_size=6)
    ),
    max_leaves=30,
)


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and indices) into a loaded document, the root excluded."""
    if isinstance(data, dict):
        items = list(data.items())
    elif isinstance(data, list):
        items = list(enumerate(data))
    else:
        return []
    out = []
    for k, v in items:
        out.append((*prefix, k))
        out.extend(_paths(v, (*prefix, k)))
    return out


def _get(data: Any, path: tuple) -> Any:
    for k in path:
        data = data[k]
    return data


def _dotted(path: tuple) -> str:
    """A path as ConfigError spells it: ``a.b[0][1]``."""
    text = ""
    for k in path:
        text += f"[{k}]" if isinstance(k, int) else (f".{k}" if text else str(k))
    return text


BOUNDS = ("gt", "ge", "lt", "le")


def _bounded_fields(cls: type, data: Any, prefix: tuple = ()) -> list[tuple[tuple, type, dict]]:
    """(path, int or float, metadata) of every bounded number the schema has for ``data``
    (a tagged union: the option the data's ``type`` picks)."""
    out = []
    hints = _hints(cls)
    data = data if isinstance(data, dict) else {}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        options = [a for a in get_args(tp) if a is not type(None)] or [tp]
        sections = [a for a in options if dataclasses.is_dataclass(a)]
        sub = data.get(f.name)
        if len(sections) > 1:
            tag = sub.get("type") if isinstance(sub, dict) else None
            sections = [a for a in sections if tag in get_args(_hints(a)["type"])]
        if sections:
            out.extend(_bounded_fields(sections[0], sub, (*prefix, f.name)))
        elif any(k in f.metadata for k in BOUNDS):
            number = int if int in options else float
            out.append(((*prefix, f.name), number, dict(f.metadata)))
    return out


def _edges(number: type, meta: dict) -> list[float | int]:
    """Values at, just inside and just outside each bound, and far beyond it."""
    out: list[float | int] = []
    for k in BOUNDS:
        if k in meta:
            b = meta[k]
            if number is int:
                out += [int(b), int(b) + 1, int(b) - 1, int(b) * 10 + 1, -abs(int(b)) - 1]
            else:
                b = float(b)
                out += [b, math.nextafter(b, math.inf), math.nextafter(b, -math.inf)]
                out += [b * 10 + 1, -abs(b) - 1, b * (1 + 1e-9)]
    return out


def _set(data: dict, path: tuple, value: Any) -> None:
    node = data
    for k in path[:-1]:
        if not isinstance(node.get(k), dict):
            node[k] = {}
        node = node[k]
    node[path[-1]] = value


@st.composite
def mutated(draw) -> tuple[str, Any]:
    """(shipped config name, its data with 1-3 mutations: numbers at and across their
    bounds, values replaced by hostile ones, keys removed, renamed or added, schema keys set
    that the file leaves at their defaults)."""
    name = draw(st.sampled_from(sorted(SHIPPED_DATA)))
    data = yaml.safe_load(SHIPPED_TEXT[name])  # a fresh copy
    ops = ["edge"] * 3 + ["replace"] * 2 + ["delete", "rename", "add", "schema"]
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        op = draw(st.sampled_from(ops))
        bounded = _bounded_fields(ExperimentConfig, data) if op == "edge" else []
        if bounded:
            path, number, meta = draw(st.sampled_from(bounded))
            _set(data, path, draw(st.sampled_from(_edges(number, meta))))
            continue
        if op == "schema":
            keys = draw(st.sampled_from(SCHEMA_PATHS)).split(".")
            node = data
            for k in keys[:-1]:
                if not isinstance(node.get(k), dict):
                    node[k] = {}
                node = node[k]
            node[keys[-1]] = draw(HOSTILE)
            continue
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, key = _get(data, path[:-1]), path[-1]
        if op == "replace":
            parent[key] = draw(HOSTILE)
        elif op == "delete":
            del parent[key]
        elif isinstance(parent, dict) and op == "rename":
            parent[key + draw(st.sampled_from(["_", "s", "x"]))] = parent.pop(key)
        elif isinstance(parent, dict):
            parent[draw(KEYS)] = draw(HOSTILE)
    return name, data


# --- properties ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_config")


def _load_text(work: Path, text: str | bytes):
    p = work / "fuzz.yaml"
    p.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "surrogatepass"))
    return _check_outcome(lambda: load_config(p))


def test_the_shipped_configs_pass_the_oracle() -> None:
    for p in SHIPPED:
        assert isinstance(_check_outcome(lambda p=p: load_config(p)), ExperimentConfig), p


@fuzz(150)
@given(DOCUMENTS)
def test_random_yaml_documents_give_a_config_error_or_a_bounded_config(work, doc) -> None:
    _load_text(work, yaml.safe_dump(doc))


@fuzz(250)
@given(mutated())
def test_mutated_shipped_configs_give_a_config_error_or_a_bounded_config(work, case) -> None:
    _name, data = case
    _load_text(work, yaml.safe_dump(data, sort_keys=False))


@fuzz(100)
@given(
    st.sampled_from(sorted(SHIPPED_DATA)),
    st.data(),
)
def test_a_mapping_for_a_scalar_names_exactly_that_key(work, name, data) -> None:
    """Every other value is valid, so the error must be at the one replaced."""
    doc = yaml.safe_load(SHIPPED_TEXT[name])
    leaves = [p for p in _paths(doc) if not isinstance(_get(doc, p), dict | list)]
    path = data.draw(st.sampled_from(leaves))
    _get(doc, path[:-1])[path[-1]] = {"fuzz": 1}
    out = _load_text(work, yaml.safe_dump(doc, sort_keys=False))
    assert isinstance(out, ConfigError), (path, out)
    assert out.key_path == _dotted(path), (path, str(out))


@fuzz(120)
@given(st.sampled_from(sorted(SHIPPED_TEXT)), st.data())
def test_byte_level_damage_to_shipped_configs(work, name, data) -> None:
    """Bytes flipped, inserted or deleted anywhere in the file's text (binary garbage too)."""
    raw = bytearray(SHIPPED_TEXT[name].encode())
    for _ in range(data.draw(st.integers(1, 6))):
        at = data.draw(st.integers(0, len(raw) - 1))
        op = data.draw(st.sampled_from(["flip", "insert", "delete"]))
        if op == "flip":
            raw[at] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "insert":
            raw[at:at] = data.draw(st.binary(min_size=1, max_size=4))
        else:
            del raw[at]
    _load_text(work, bytes(raw))


@fuzz(60)
@given(st.sampled_from(sorted(SHIPPED_TEXT)), st.data())
def test_a_repeated_key_line_is_a_duplicate_key_error(work, name, data) -> None:
    lines = SHIPPED_TEXT[name].splitlines()
    keyed = [
        i
        for i, line in enumerate(lines)
        if re.match(r"^\s*[a-z_]+:\s*[^\s#\[{]", line) and not line.lstrip().startswith("-")
    ]
    i = data.draw(st.sampled_from(keyed))
    out = _load_text(work, "\n".join(lines[: i + 1] + [lines[i]] + lines[i + 1 :]) + "\n")
    assert isinstance(out, ConfigError) and "duplicate key" in out.allowed, str(out)
    assert f"line {i + 1} and again on line {i + 2}" in out.allowed, str(out)


@fuzz(150)
@given(st.binary(max_size=300))
def test_random_bytes_give_a_config_error_or_a_bounded_config(work, raw) -> None:
    _load_text(work, raw)


@fuzz(40)
@given(
    st.sampled_from(["name", "setpoint.steps", "controller", "nokey"]),
    st.integers(1, 9),
    st.integers(1, 9),
    st.integers(1, 200),
    st.sampled_from(["[", "{a: "]),
)
def test_alias_bombs_and_deep_nesting_are_refused(work, key, levels, width, depth, opener):
    """An alias bomb of ``levels`` x ``width`` and nesting ``depth`` deep under ``key``."""
    top, _, sub = key.partition(".")
    lines = [f"{top}:"] + ([f"  {sub}:"] if sub else [])
    ind = "    " if sub else "  "
    lines.append(f"{ind}- &a0 [{', '.join(['1'] * width)}]")
    for lv in range(1, levels):
        lines.append(f"{ind}- &a{lv} [{', '.join([f'*a{lv - 1}'] * width)}]")
    closer = "]" if opener == "[" else "}"
    lines.append(f"deep: {opener * depth}0{closer * depth}")
    out = _load_text(work, "\n".join(lines) + "\n")
    assert isinstance(out, ConfigError), out


# --- the real CLI ----------------------------------------------------------------------------


def _hil_check(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", "config", "check", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )


@fuzz(4)
@given(mutated())
def test_hil_config_check_exits_0_or_2_never_a_traceback(work, case) -> None:
    _name, data = case
    expected = _load_text(work, yaml.safe_dump(data, sort_keys=False))
    r = _hil_check(work / "fuzz.yaml")
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    if isinstance(expected, ConfigError):
        assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
        assert len(r.stderr.splitlines()) == 1 and "config error" in r.stderr, r.stderr
    else:
        assert r.returncode == 0, (r.returncode, r.stderr[-2000:])


def test_hil_config_check_on_garbage_bytes_exits_2(work) -> None:
    p = work / "garbage.yaml"
    p.write_bytes(bytes(range(256)) * 4)
    r = _hil_check(p)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr


# --- the defects this fuzzing found, pinned --------------------------------------------------


@pytest.mark.parametrize(
    ("section", "value", "key"),
    [
        ({"rig": {"model": {"type": []}}}, [], "rig.model.type"),  # was TypeError: unhashable
        ({"rig": {"model": {"type": {"a": 1}}}}, {"a": 1}, "rig.model.type"),
        ({"encoder": {"quadrature": True}}, True, "encoder.quadrature"),  # was accepted as 1
        ({"encoder": {"quadrature": 4.0}}, 4.0, "encoder.quadrature"),  # was kept as a float
        ({"encoder": {"sign": 1.0}}, 1.0, "encoder.sign"),
    ],
)
def test_found_values_are_config_errors_at_their_key(work, section, value, key) -> None:
    doc = {**yaml.safe_load(SHIPPED_TEXT["ma_hori_stable.yaml"]), **section}
    out = _load_text(work, yaml.safe_dump(doc))
    assert isinstance(out, ConfigError) and out.key_path == key and out.value == value, out


@pytest.mark.parametrize("key", ["\n", "a\x1b[2Jb", "\r", "\x07"])
def test_an_unprintable_unknown_key_is_shown_escaped(work, key) -> None:
    """Found by the fuzzer: a key with a newline (or a terminal escape) reached the one-line
    error message raw."""
    out = _load_text(work, yaml.safe_dump({key: 1}))
    assert isinstance(out, ConfigError) and out.key_path == repr(key), out
    assert "\x1b" not in str(out) and "\x07" not in str(out)
