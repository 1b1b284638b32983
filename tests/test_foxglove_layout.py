"""docs/foxglove-layout.json names only what a fresh `hil sim` log has.

Every Plot path (``/topic.field.sub``) must be a declared field of its topic's schema and
carry a plottable value (a number, or a boolean drawn as 0/1) in at least one message of a
fresh log; the Log panel's topic must be there with Foxglove's ``foxglove.Log`` schema; every
panel the layout tree places has a config, and every config is placed.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.mcapio import LogReader

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"


def layout() -> dict:
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


def placed(node: object) -> list[str]:
    """Panel ids in a layout tree (a panel id, or a split with first and second)."""
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict) and {"first", "second", "direction"} <= set(node), node
    return placed(node["first"]) + placed(node["second"])


def plot_paths() -> list[str]:
    return [
        p["value"]
        for pid, cfg in layout()["configById"].items()
        if pid.startswith("Plot!")
        for p in cfg["paths"]
    ]


def split_path(value: str) -> tuple[str, list[str]]:
    """``/hil/cycle.speed_rad_s`` -> (``/hil/cycle``, [``speed_rad_s``]): topics have no dot."""
    topic, *fields = value.split(".")
    return topic, fields


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> LogReader:
    d = tmp_path_factory.mktemp("layout_log")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["sim", "--duration", "1", "--json", "-q", "--log-dir", str(d)]) in (0, None)
    return LogReader(json.loads(out.getvalue())["log"])


def _lookup(value: object, fields: list[str]) -> object:
    for f in fields:
        if not isinstance(value, dict) or f not in value:
            return None
        value = value[f]
    return value


def _declared(schema: dict, fields: list[str]) -> bool:
    for f in fields:
        schema = schema.get("properties", {}).get(f)
        if schema is None:
            return False
    return schema.get("type") in ("number", "integer", "boolean")


def test_every_panel_is_placed_and_configured() -> None:
    doc = layout()
    assert sorted(placed(doc["layout"])) == sorted(doc["configById"])
    kinds = {pid.split("!")[0] for pid in doc["configById"]}
    assert kinds == {"Plot", "RosOut"}
    assert len(plot_paths()) >= 4


@pytest.mark.parametrize("value", plot_paths())
def test_every_plot_path_is_a_plottable_field_of_a_fresh_log(sim_log: LogReader, value) -> None:
    topic, fields = split_path(value)
    channels = sim_log.channels()
    assert topic in channels, f"{value}: no topic {topic} in {sorted(channels)}"
    assert fields and _declared(channels[topic][1], fields), f"{value}: not a declared number"
    values = [_lookup(r, fields) for r in sim_log.records(topic)]
    assert any(isinstance(v, int | float) for v in values), f"{value}: no value in the log"


def test_the_log_panel_reads_the_events_topic(sim_log: LogReader) -> None:
    (events,) = [c for pid, c in layout()["configById"].items() if pid.startswith("RosOut!")]
    topic = events["topicToRender"]
    assert sim_log.channels()[topic][0] == "foxglove.Log"
    assert list(sim_log.records(topic))
