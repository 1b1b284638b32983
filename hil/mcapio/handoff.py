"""The loop's hand-off to the writer process: a cycle's records as one orjson call.

Why: encoding each record to its final JSON in the loop's thread (``schemas.encode``, five
calls, each with its own ``null`` bookkeeping, then pickling the list) cost 9-25 us a cycle
on this machine; one ``orjson.dumps`` of the whole batch costs about a third of that and the
writer process, not the loop, builds each record's JSON from it (bench/bench_writer.py).

A batch frame is ``orjson.dumps([now_ns, len(items), items])`` with ``items`` the caller's
``(topic, record, log_time_ns | None)`` tuples as JSON arrays; it starts with ``[``, so the
ring tells it from a pickled frame (``\\x80``). JSON loses one distinction the log keeps:
orjson writes both None and NaN/inf as ``null``. So the hand-off uses a batch frame only when
every ``null`` in it is a known top-level None (a record's value or a log time): the count of
``null`` tokens equals the number of those Nones, checked against the positions the last
batch had (a frame's ``channel``, a wall-clock run's log times: two to seven lookups).
numpy scalars and arrays are written as their values. Anything else (a NaN, a nested None,
``null`` inside a string, integers beyond 64 bits) returns None and the caller takes the exact path, ``schemas.encode`` per record.
The writer then drops the top-level None values and writes ``orjson.dumps(record)``: the
same bytes ``schemas.encode`` gives (tests/test_mcap_handoff.py compares them).
"""

from __future__ import annotations

from collections.abc import Sequence

from orjson import OPT_SERIALIZE_NUMPY as _NUMPY
from orjson import dumps as _dumps
from orjson import loads as _loads

#: where the last batch had its Nones: (item index, record key), or (item index, None) for a
#: log time of None (a wall-clock run: "now")
_Positions = tuple[tuple[int, "str | None"], ...]
_last: list[_Positions] = [()]
_MISSING = object()


def _holds(items: Sequence, positions: _Positions) -> bool:
    """Every guessed position of ``items`` holds a None."""
    try:
        for i, key in positions:
            item = items[i]
            if (item[2] if key is None else item[1].get(key, _MISSING)) is not None:
                return False
    except (IndexError, AttributeError, TypeError):
        return False
    return True


def _none_positions(items: Sequence) -> _Positions:
    """Every top-level None of ``items``: record values (str keys only) and log times."""
    out: list[tuple[int, str | None]] = []
    for i, (_topic, record, t) in enumerate(items):
        out.extend((i, k) for k, v in record.items() if v is None and type(k) is str)
        if t is None:
            out.append((i, None))
    return tuple(out)


def encode_batch(items: Sequence, now_ns: int) -> bytes | None:
    """One frame for ``items`` (``(topic, record, log_time_ns)``), or None when JSON cannot
    carry them exactly (the caller encodes each record with ``schemas.encode`` instead)."""
    try:
        # numpy scalars as their values (a FO-PI's output is numpy.float64): the option costs
        # nothing measurable here, a failed call and a retry 3-4 us
        data = _dumps([now_ns, len(items), items], None, _NUMPY)
    except TypeError:  # integers beyond 64 bits, non-str keys, other objects
        return None
    if b"null" not in data:  # one scan (the common case), then a count only with nulls
        return data
    n = data.count(b"null")
    positions = _last[0]
    if n == len(positions) and _holds(items, positions):
        return data
    try:
        positions = _none_positions(items)
    except (TypeError, ValueError, AttributeError):
        return None
    if n != len(positions):
        return None  # a NaN/inf, a nested None or "null" in a string: the exact path
    _last[0] = positions
    return data


#: between two items of a batch: the end of one ``[topic, record, t]``, the next's topic.
#: Never inside a JSON string (a quote there is always escaped), so only the structure has it.
_SEP = b'],["'
_HEAD = b',[["'
_topics: dict[bytes, str] = {}


def decode_batch(payload: bytes | memoryview) -> list[tuple[str, int, bytes]]:
    """The writer's side: ``(topic, log_time_ns, JSON bytes)`` per record, in order, the
    JSON as ``schemas.encode`` writes it (top-level None values omitted).

    Split at the separators (one C call) and each record's JSON cut out of the batch as it
    is, never parsed: the hand-off checked that every ``null`` is a top-level None, so its
    members are cut from the bytes. A frame this cannot read (more parts than items: a
    record holding the separator; a topic with escapes; a log time that is not an integer)
    is parsed in full instead.
    """
    data = bytes(payload)
    try:
        return _split(data)
    except (ValueError, KeyError):
        return _parse(data)


def _split(data: bytes) -> list[tuple[str, int, bytes]]:
    parts = data.split(_SEP)
    head = parts[0]
    c = head.index(_HEAD)
    now_ns, n_items = (int(x) for x in head[1:c].split(b","))
    if len(parts) != n_items:
        raise ValueError("a record holds the separator")  # nested arrays of strings
    parts[0] = head[c + 4 :]
    parts[-1] = parts[-1][:-3]  # the closing "]]]"
    out = []
    nulls = b"null" in data  # one scan of the frame, not one per record
    for part in parts:
        q = part.index(b'",')
        tb = part[:q]
        topic = _topics.get(tb) or _topic(tb)
        r = part.rindex(b",")
        body, t = part[q + 2 : r], part[r + 1 :]
        if nulls and b"null" in body:
            body = _cut_nulls(body)
        out.append((topic, now_ns if t == b"null" else int(t), body))
    return out


def _topic(tb: bytes) -> str:
    if b"\\" in tb or len(_topics) > 256:
        raise ValueError("escaped topic")  # the full parse reads it
    topic = _topics[tb] = tb.decode()
    return topic


def _cut_nulls(body: bytes) -> bytes:
    """``body`` without its ``"key":null`` members (each ``null`` is one, the hand-off
    checked): the key's opening quote is the nearest quote before its closing one, and
    follows ``{`` or ``,`` (else a key with an escaped quote: ValueError, the full parse)."""
    while (i := body.find(b":null")) >= 0:
        k = body.rfind(b'"', 0, i - 1)
        before = body[k - 1 : k]
        if k < 1 or body[i - 1 : i] != b'"' or before not in (b"{", b","):
            raise ValueError("not a plain member")
        end = i + 5
        if before == b",":
            body = body[: k - 1] + body[end:]
        elif body[end : end + 1] == b",":
            body = body[:k] + body[end + 1 :]
        else:
            body = body[:k] + body[end:]
    return body


def _parse(data: bytes) -> list[tuple[str, int, bytes]]:
    """The full parse: every record decoded, its None values dropped and encoded again."""
    now_ns, _n, items = _loads(data)
    out = []
    for topic, record, t in items:
        if type(record) is dict and None in record.values():
            record = {k: v for k, v in record.items() if v is not None}
        out.append((topic, now_ns if t is None else t, _dumps(record)))
    return out
