"""hil/replay/fastread.py: the fast path gives what LogReader.messages gives, and decode what
schemas.decode gives, on finished, damaged, unfinished and rotated logs."""

from __future__ import annotations

import json
import struct

import pytest

from hil.mcapio import LogReader, schemas
from hil.mcapio.reader import PartsReader
from hil.mcapio.topics import CONFIG, CYCLE, EVENTS, TOPICS
from hil.replay import fastread
from hil.replay.window import open_run
from tests.test_replay_check import CONFIGS, check, sim_log, write_config


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def log(tmp_path_factory, request):
    """A 1 s sim log (chunks compressed as the param says; with none, the chunk CRC is the
    only guard against a damaged chunk), with one record holding NaN and -inf."""
    import dataclasses

    from hil.config import load_config
    from hil.daemon.inprocess_rig import run_sim
    from hil.mcapio import config_record, open_sink

    tmp = tmp_path_factory.mktemp("fastread")
    cfg = load_config(CONFIGS / "ma_hori_stable.yaml")
    cfg = dataclasses.replace(
        cfg, logging=dataclasses.replace(cfg.logging, compression=request.param)
    )
    sink = open_sink(tmp, cfg.logging, run_name="fast")
    sink.put(CONFIG, config_record(cfg), 0)
    sink.put(CYCLE, {"seq": 10**6, "speed_rad_s": float("nan"), "x": float("-inf")}, 0)
    run_sim(cfg, sink, duration_s=1.0)
    return sink.close().path


def _slow(reader, topics):
    return [(m.topic, m.log_time_ns, m.data) for m in reader.messages(topics)]


@pytest.mark.parametrize("topics", [[CYCLE], [CONFIG, EVENTS], list(TOPICS)])
def test_finished_log_same_messages_same_order(log, topics):
    r = LogReader(log)
    notes: list[str] = []
    fast = list(fastread.messages(r, topics, notes))
    assert fast == _slow(r, topics) and fast and not notes


def test_decode_equals_schemas_decode_bit_for_bit(log):
    for m in LogReader(log).messages():
        a, b = fastread.decode(m.data), schemas.decode(m.data)
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
        for k, v in a.items():
            if isinstance(v, float):
                assert struct.pack("<d", v) == struct.pack("<d", b[k]) or (v != v and b[k] != b[k])
    nan = next(
        r
        for r in map(fastread.decode, (m.data for m in LogReader(log).messages([CYCLE])))
        if r["seq"] == 10**6
    )
    assert nan["speed_rad_s"] != nan["speed_rad_s"] and nan["x"] == float("-inf")


def _chunk_offsets(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return list(make_reader(f).get_summary().chunk_indexes)


def test_a_damaged_chunk_is_skipped_as_the_reader_skips_it(log, tmp_path):
    bad = tmp_path / "bad.mcap"
    data = bytearray(log.read_bytes())
    ci = _chunk_offsets(log)[1]
    at = ci.chunk_start_offset + ci.chunk_length - 100  # inside its compressed records
    data[at] ^= 0xFF
    bad.write_bytes(bytes(data))
    r = LogReader(bad)
    notes: list[str] = []
    fast = list(fastread.messages(r, [CYCLE], notes))
    slow = _slow(r, [CYCLE])
    assert fast == slow and r.report.chunks_bad == 1
    assert len(notes) == 1 and f"byte {ci.chunk_start_offset}" in notes[0]


def test_an_unfinished_log_reads_through_recovery(log, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    r = LogReader(cut)
    assert not r.complete
    fast = list(fastread.messages(r, [CYCLE]))
    assert fast == _slow(r, [CYCLE]) and fast


def test_a_rotated_set_is_one_run_for_the_check(capsys, tmp_path):
    def edit(d: dict) -> None:
        d["logging"]["rotate_bytes"] = 1 << 20  # the smallest: a 6 s log is ~2 MB

    cfg = write_config(tmp_path, "ma_hori_stable", "rotated", edit)
    _, s = sim_log(capsys, tmp_path, cfg, "--duration", "6.0")
    parts = s["log_parts"]
    assert len(parts) >= 2, s
    r = open_run(parts[-1])
    assert isinstance(r, PartsReader)
    assert list(fastread.messages(r, [CYCLE])) == _slow(r, [CYCLE])
    rc, out = check(capsys, parts[-1])
    assert rc == 0 and out["compared"] == s["cycles"], out
