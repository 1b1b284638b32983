"""The JSON Schema of a config dataclass tree, from the metadata the loader checks.

It reads what :mod:`hil.schema` reads (type hints and ``field(metadata=...)``), so an editor
sees the same keys, types, enums, bounds and docs as :func:`hil.schema.from_mapping`
enforces: ``doc`` and ``unit`` become ``description``; ``gt``/``ge``/``lt``/``le`` become
``exclusiveMinimum``/``minimum``/``exclusiveMaximum``/``maximum`` on the number (also inside
``X | None``); ``Literal`` is an ``enum``; ``tuple[X, ...]`` an array, a fixed tuple an
array of that length; a dataclass an object with no unknown keys; a tagged union
(dataclasses with a ``type: Literal`` field) a ``oneOf`` whose branches require ``type``.
Checks written in ``__post_init__`` (across fields) are not expressible here: ``hil config
check`` is the authority; so is it for one case JSON Schema cannot say: it counts ``1.0``
as an ``integer``, the loader wants ``1``. JSON Schema draft-07, what most YAML editors read.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from hil.schema import to_plain

DIALECT = "http://json-schema.org/draft-07/schema#"
_SCALARS = {bool: "boolean", int: "integer", float: "number", str: "string"}
_BOUNDS = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}


def json_schema(cls: type, title: str | None = None) -> dict[str, Any]:
    """The draft-07 JSON Schema of dataclass ``cls`` (a whole config file)."""
    schema: dict[str, Any] = {"$schema": DIALECT}
    if title:
        schema["title"] = title
    schema.update(object_schema(cls))
    return schema


def object_schema(cls: type, *, tagged: bool = False) -> dict[str, Any]:
    """One dataclass: its init fields as properties; ``tagged``: ``type`` is required."""
    hints = get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    required = [f.name for f in fields if _required(f) or (tagged and f.name == "type")]
    schema: dict[str, Any] = {"type": "object"}
    doc = (cls.__doc__ or "").strip().splitlines()
    if doc and not doc[0].startswith(cls.__name__ + "("):  # not the dataclass's generated doc
        schema["description"] = doc[0]
    schema["properties"] = {f.name: field_schema(f, hints[f.name]) for f in fields}
    if required:
        schema["required"] = required
    schema["additionalProperties"] = False
    return schema


def _required(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def field_schema(f: dataclasses.Field, tp: Any) -> dict[str, Any]:
    """One field: its type's schema, with the field's doc, unit and plain default."""
    meta = dict(f.metadata)
    schema = type_schema(tp, meta)
    doc = meta.get("doc", "")
    if meta.get("unit"):
        doc = f"{doc} (unit {meta['unit']})" if doc else f"unit {meta['unit']}"
    if doc:
        schema = {"description": doc, **schema}
    if f.default is not dataclasses.MISSING and not dataclasses.is_dataclass(f.default):
        schema["default"] = to_plain(f.default)
    return schema


def type_schema(tp: Any, meta: dict | None = None) -> dict[str, Any]:
    """The schema of one type hint; ``meta`` bounds apply to its numbers."""
    meta = meta or {}
    origin = get_origin(tp)
    if tp is Any:
        return {}
    if tp is type(None):
        return {"type": "null"}
    if origin in (Union, types.UnionType):
        return _union_schema(get_args(tp), meta)
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if origin is tuple:
        return _tuple_schema(get_args(tp))
    if dataclasses.is_dataclass(tp):
        return object_schema(tp)
    if tp in _SCALARS:
        return _scalar_schema(tp, meta)
    raise TypeError(f"no JSON Schema for config type {tp!r}")


def _scalar_schema(tp: type, meta: dict) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": _SCALARS[tp]}
    if tp in (int, float):  # the loader checks bounds on numbers only (bool is not one)
        schema.update({kw: meta[key] for key, kw in _BOUNDS.items() if key in meta})
    return schema


def _union_schema(args: tuple, meta: dict) -> dict[str, Any]:
    options = [a for a in args if a is not type(None)]
    if len(options) > 1 and all(dataclasses.is_dataclass(a) for a in options):
        branches = [{"oneOf": [object_schema(a, tagged=True) for a in options]}]
    else:
        branches = [type_schema(a, meta) for a in options]
    if len(options) < len(args):
        branches.append({"type": "null"})
    return branches[0] if len(branches) == 1 else {"anyOf": branches}


def _tuple_schema(args: tuple) -> dict[str, Any]:
    if len(args) == 2 and args[1] is Ellipsis:
        return {"type": "array", "items": type_schema(args[0])}
    return {
        "type": "array",
        "items": [type_schema(a) for a in args],
        "additionalItems": False,
        "minItems": len(args),
        "maxItems": len(args),
    }
