"""Typed, validated loading of plain mappings (from YAML) into frozen dataclasses.

Any dataclass can be a config section: its fields' type hints say what is accepted, and
``field(metadata=...)`` adds range checks and documentation, with these keys:

- ``doc``: one line for the config reference; ``unit``: the unit, e.g. ``"s"``, ``"Nm"``;
- ``gt``, ``ge``, ``lt``, ``le``: numeric bounds (exclusive / inclusive);
- ``max_length`` (strings: at most this many characters; :data:`MAX_STRING` when not
  given), ``pattern`` (strings: a regular expression the whole value must match, with
  ``pattern_doc`` saying it in words), ``max_items`` (``tuple[X, ...]``: at most this many).

Sections defined outside ``hil`` (``plant_emulator.params``, ``drivers.encoder``) use the
same plain metadata dict, so they need no import from here. A union of dataclasses that
each have a ``type: Literal[...]`` field is a tagged union: the mapping's ``type`` key picks
the class. Errors are :class:`ConfigError` naming the key path, the value and what is
allowed (the value shown cut to :data:`REPR_LIMIT` characters); unknown keys are errors
with a "did you mean".
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import re
import reprlib
import types
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

#: the most characters of a bad value an error message shows ("..." marks the cut)
REPR_LIMIT = 80
#: the longest string any key accepts unless its metadata says ``max_length``
MAX_STRING = 4096

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxlist, _repr.maxtuple, _repr.maxdict = 3, 8, 8, 8
_repr.maxstring = _repr.maxother = _repr.maxlong = REPR_LIMIT


def short_repr(value: Any, limit: int = REPR_LIMIT) -> str:
    """``repr(value)`` cut to ``limit`` characters, in time and memory bounded by ``limit``
    (reprlib: nested containers are never printed whole)."""
    try:
        text = _repr.repr(value)
    except Exception:  # e.g. an int beyond sys.get_int_max_str_digits()
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def key_text(key: Any, limit: int = 40) -> str:
    """A mapping key as an error's key path shows it: as written when printable, else its
    repr (a newline or an escape sequence in a key must not reach the terminal raw)."""
    if isinstance(key, str) and key.isprintable():
        return _short(key, limit)
    return short_repr(key, limit)


def _close(word: Any, options: list[str]) -> list[str]:
    """difflib's closest option, only for a short word (its cost grows with the length)."""
    word = _short(str(word), 200) if not isinstance(word, int) or abs(word) < 10**40 else ""
    return difflib.get_close_matches(word, options, n=1) if len(word) < 100 else []


class ConfigError(ValueError):
    """A config value that cannot be accepted. ``str()`` is the message a user sees."""

    def __init__(self, key_path: str, value: Any, allowed: str, file: str | None = None):
        self.key_path = key_path
        self.value = value
        self.allowed = allowed
        self.file = file
        super().__init__(self._message())

    def _message(self) -> str:
        where = f"{self.file}: " if self.file else ""
        key = self.key_path or "<top level>"
        return f"{where}{key} = {short_repr(self.value)}: {self.allowed}"

    def with_file(self, file: str) -> ConfigError:
        return ConfigError(self.key_path, self.value, self.allowed, file)


_MISSING = object()


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if tp is type(None):
        return "null"
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " | ".join(_type_name(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The class's resolved type hints, once per class (resolving the string annotations
    costs more than the rest of a config's conversion); callers only read the dict."""
    return get_type_hints(cls)


def _bounds_text(meta: dict) -> str:
    parts = [
        f"{op} {meta[k]}"
        for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
        if k in meta
    ]
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    return f" {' and '.join(parts)}{unit}" if parts else ""


def _check_bounds(value: float, meta: dict, path: str) -> None:
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    checks = (
        ("gt", lambda v, b: v > b, "> {b}"),
        ("ge", lambda v, b: v >= b, ">= {b}"),
        ("lt", lambda v, b: v < b, "< {b}"),
        ("le", lambda v, b: v <= b, "<= {b}"),
    )
    parts = [fmt.format(b=meta[k]) for k, _, fmt in checks if k in meta]
    for key, ok, _fmt in checks:
        if key in meta and not ok(value, meta[key]):
            raise ConfigError(path, value, f"must be {' and '.join(parts)}{unit}")


def convert(tp: Any, value: Any, path: str, meta: dict | None = None) -> Any:
    """Convert ``value`` to type ``tp`` or raise :class:`ConfigError` at ``path``."""
    meta = meta or {}
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(path, value, f"must be {_type_name(tp)}, not null")
        options = [a for a in args if a is not type(None)]
        if all(dataclasses.is_dataclass(a) for a in options) and len(options) > 1:
            return _convert_tagged(options, value, path)
        errors = []
        for option in options:
            try:
                return convert(option, value, path, meta)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(path, value, f"must be {_type_name(tp)}")
    if value is None:
        raise ConfigError(path, value, f"must be {_type_name(tp)}, not null")
    if origin is Literal:
        allowed = get_args(tp)
        # equal and of the same type: true is not 1 and 4.0 is not 4 (YAML says which it is)
        if not any(value == a and type(value) is type(a) for a in allowed):
            close = _close(value, [str(a) for a in allowed])
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(path, value, f"must be one of {', '.join(map(repr, allowed))}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(path, value, f"must be a {_type_name(tp)}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            most = meta.get("max_items")
            if most is not None and len(value) > most:
                raise ConfigError(
                    path, value, f"must have at most {most} items ({len(value)} given)"
                )
            return tuple(convert(args[0], v, _join(path, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(path, value, f"must have {len(args)} items: {_type_name(tp)}")
        return tuple(
            convert(a, v, _join(path, i)) for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, value, "must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, value, "must be an integer")
        _check_bounds(value, meta, path)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, value, "must be a number")
        try:
            number = float(value)
        except OverflowError:  # an int beyond the float range (~1.8e308)
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(path, value, "must be a finite number" + _bounds_text(meta))
        value = number
        _check_bounds(value, meta, path)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, value, "must be a string")
        most = meta.get("max_length", MAX_STRING)
        if len(value) > most:
            raise ConfigError(
                path, value, f"must be at most {most} characters long ({len(value)} given)"
            )
        pattern = meta.get("pattern")
        if pattern is not None and not re.fullmatch(pattern, value):
            raise ConfigError(path, value, f"must be {meta.get('pattern_doc', pattern)}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {path}")


def _convert_tagged(options: list[type], value: Any, path: str) -> Any:
    tags: dict[str, type] = {}
    for cls in options:
        hint = _hints(cls).get("type")
        if get_origin(hint) is not Literal:
            raise TypeError(f"{cls.__name__} in a tagged union needs a `type: Literal[...]` field")
        for tag in get_args(hint):
            tags[tag] = cls
    if not isinstance(value, dict):
        raise ConfigError(path, value, f"must be a mapping with `type` one of {', '.join(tags)}")
    tag = value.get("type", _MISSING)
    if tag is _MISSING:
        raise ConfigError(_join(path, "type"), None, f"is required: one of {', '.join(tags)}")
    if not isinstance(tag, str) or tag not in tags:  # a list or mapping is no tag
        close = _close(tag, list(tags))
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(_join(path, "type"), tag, f"must be one of {', '.join(tags)}{hint}")
    return from_mapping(tags[tag], value, path)


def from_mapping(cls: type, data: Any, path: str = "") -> Any:
    """Build dataclass ``cls`` from a mapping, checking every key, type and bound."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, data, f"must be a mapping with keys {', '.join(field_names(cls))}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            close = _close(key, list(fields))
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                _join(path, key_text(key)),
                data[key],
                f"unknown key{hint} (allowed: {', '.join(fields)})",
            )
    kwargs = {}
    for name, f in fields.items():
        sub = _join(path, name)
        if name in data:
            kwargs[name] = convert(hints[name], data[name], sub, dict(f.metadata))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(sub, None, f"is required ({_type_name(hints[name])})")
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        # __post_init__ checks raise with a path relative to the section.
        raise ConfigError(
            _join(path, exc.key_path) if exc.key_path else path, exc.value, exc.allowed
        ) from None
    return obj


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.init]


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain dicts/lists (for YAML/JSON output and the MCAP config topic)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj


def reference_rows(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key path, type, default, doc) rows for the config reference, walking nested sections."""
    rows: list[tuple[str, str, str, str]] = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        key = _join(prefix, f.name)
        doc = f.metadata.get("doc", "")
        unit = f.metadata.get("unit")
        bounds = [
            f"{op} {f.metadata[k]}"
            for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
            if k in f.metadata
        ]
        if "max_length" in f.metadata:
            bounds.append(f"at most {f.metadata['max_length']} characters")
        if "pattern" in f.metadata:
            bounds.append(f.metadata.get("pattern_doc", f"matching {f.metadata['pattern']}"))
        if "max_items" in f.metadata:
            bounds.append(f"at most {f.metadata['max_items']} items")
        extra = ", ".join(([f"unit {unit}"] if unit else []) + bounds)
        if extra:
            doc = f"{doc} ({extra})" if doc else f"({extra})"
        if f.default is not dataclasses.MISSING:
            default = repr(f.default) if not dataclasses.is_dataclass(f.default) else "(section)"
        elif f.default_factory is not dataclasses.MISSING:
            default = "(section)"
        else:
            default = "required"
        options = (
            [a for a in get_args(tp) if a is not type(None)]
            if get_origin(tp) in (Union, types.UnionType)
            else [tp]
        )
        dc_options = [a for a in options if dataclasses.is_dataclass(a)]
        if dc_options:
            if len(dc_options) > 1:
                tags = [get_args(_hints(a)["type"])[0] for a in dc_options]
                rows.append((key, "tagged: " + " | ".join(tags), default, doc))
                for a, tag in zip(dc_options, tags, strict=True):
                    rows.extend(reference_rows(a, f"{key}[type={tag}]"))
            else:
                rows.append((key, "section", default, doc))
                rows.extend(reference_rows(dc_options[0], key))
        else:
            rows.append((key, _type_name(tp), default, doc))
    return rows
