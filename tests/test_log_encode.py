"""schemas.encode's fast path (orjson) against a reference written here: a top-level None
omitted, a NaN/inf omitted from an object (``null`` in a list) and named in ``nonfinite``, a
nested None as null, for any mix of top-level and nested values, and whatever the guess of
None keys the previous records left."""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.mcapio import schemas

KEYS = st.sampled_from(["a", "b", "c", "channel", "null", "x"])
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["", "null", "a:null", 'q"uote']),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(KEYS, inner, max_size=3)),
    max_leaves=6,
)
RECORDS = st.dictionaries(KEYS, VALUES, max_size=6)


def reference(record: dict) -> dict:
    """What a reader must get back: non-finite floats as None, their paths in nonfinite."""
    found: dict[str, str] = {}

    omit = object()

    def walk(v, path: str):
        if isinstance(v, float) and not math.isfinite(v):
            found[path] = "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
            return omit
        if isinstance(v, dict):
            pairs = ((k, walk(x, f"{path}.{k}" if path else k)) for k, x in v.items())
            return {k: x for k, x in pairs if x is not omit}
        if isinstance(v, list):
            return [
                None if x is omit else x for x in (walk(x, f"{path}[{i}]") for i, x in enumerate(v))
            ]
        return v

    out = walk({k: v for k, v in record.items() if v is not None}, "")
    if found:
        out["nonfinite"] = {**out.get("nonfinite", {}), **found}
    return out


@settings(max_examples=400, deadline=None)
@given(st.lists(RECORDS, min_size=1, max_size=4))
def test_encode_equals_the_reference_in_any_order(records: list[dict]) -> None:
    for rec in records:  # each record after the others: the None-key guess moves
        got = json.loads(schemas.encode(rec))
        want = reference(rec)
        assert got == want, (rec, got, want)


def test_the_guess_never_hides_a_nan() -> None:
    tx = {"channel": None, "timestamp_s": 1.5}
    assert json.loads(schemas.encode(tx)) == {"timestamp_s": 1.5}  # the guess: ("channel",)
    for rec, flags in (
        ({"channel": None, "timestamp_s": math.nan}, {"timestamp_s": "nan"}),
        ({"channel": math.inf, "b": None}, {"channel": "inf"}),
        ({"channel": None, "x": {"channel": -math.inf}}, {"x.channel": "-inf"}),
        ({"channel": None, "x": [math.nan]}, {"x[0]": "nan"}),
    ):
        assert json.loads(schemas.encode(rec)).get("nonfinite") == flags, rec


def test_numpy_values_take_the_fast_path_exactly() -> None:
    rec = {"w": np.float64(0.1), "n": np.int64(-3), "v": np.arange(3), "ok": np.bool_(True)}
    assert json.loads(schemas.encode(rec)) == {"w": 0.1, "n": -3, "v": [0, 1, 2], "ok": True}
    assert json.loads(schemas.encode({"w": np.float64("nan")})) == {"nonfinite": {"w": "nan"}}
