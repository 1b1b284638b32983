"""The plant's precomputed flow tables are built once per rig and process (a sweep builds the
same plant for every point), and a plant built on cached tables integrates the same bits as
one built from nothing.

The reference is a plant built with the cache emptied first, so it computes every table
itself; compared: the state after each advance, bit for bit (``tobytes``), over steps that
use the custom blocks (0.2 + 0.8 ms per cycle, the embedded default's computation delay).
"""

from __future__ import annotations

import numpy as np
import pytest

from hil.config import config_to_dict, load_config, parse_config
from plant_emulator import integrate
from plant_emulator.integrate import PiecewiseAffineFlow, Region
from plant_emulator.models import make_plant

STEPS = ((0.0002, 0.8), (0.0008, -0.3)) * 150  # (dt, u): custom blocks after 3 uses


def _cfg(backlash_deg: float = 0.5):
    data = config_to_dict(load_config("configs/ma_hori_stable.yaml"))
    data["rig"]["model"]["backlash_deg"] = backlash_deg
    return parse_config(data, "test")


def _trace(plant) -> list[bytes]:
    out = []
    for dt, u in STEPS:
        plant.advance(dt, u)
        out.append(plant._z.tobytes())
    return out


def _fresh(cfg) -> list[bytes]:
    saved = dict(integrate._TABLES)
    integrate._TABLES.clear()
    try:
        return _trace(make_plant(cfg.rig, cfg.encoder))
    finally:
        integrate._TABLES.clear()
        integrate._TABLES.update(saved)


@pytest.mark.parametrize("backlash_deg", [0.5, 0.6])
def test_a_plant_on_cached_tables_integrates_the_bits_of_a_fresh_one(backlash_deg) -> None:
    cfg = _cfg(backlash_deg)
    want = _fresh(cfg)
    first = make_plant(cfg.rig, cfg.encoder)
    second = make_plant(cfg.rig, cfg.encoder)
    assert second._flow._phi is first._flow._phi  # the tables were built once
    assert _trace(first) == want
    assert _trace(second) == want  # custom blocks now taken from the first one's
    assert second._flow._custom  # ... and the trace did use them


def test_another_rig_gets_its_own_tables() -> None:
    a, b = _cfg(0.5), _cfg(0.6)
    pa, pb = make_plant(a.rig, a.encoder), make_plant(b.rig, b.encoder)
    assert pb._flow._phi is not pa._flow._phi
    assert _trace(pb) == _fresh(b)
    assert _trace(pa) != _trace(make_plant(b.rig, b.encoder))  # the rigs do differ


def _free_flow(edge: float, grid_points: int):
    """A free mass (x' = v) whose region ends at x = ``edge`` (guard edge - x >= 0), then a
    constant braking beyond it: the same generators whatever the edge, other guards."""
    free = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    brake = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -0.5], [0.0, 0.0, 0.0]])
    regions = [
        Region(free, np.array([[-1.0, 0.0, edge]])),
        Region(brake, np.array([[1.0, 0.0, -edge]])),
    ]
    return PiecewiseAffineFlow(
        regions, lambda r, g, z: 1 - r, grid_step_s=0.01, grid_points=grid_points
    )


@pytest.mark.parametrize(("edges", "points"), [((1.0, 2.0), (8, 8)), ((2.0, 2.0), (3, 8))])
def test_flows_that_differ_only_in_a_guard_or_the_grid_share_no_tables(
    edges, points, monkeypatch
) -> None:
    """From x = 0 at 1 m/s for 1.5 s, on the same generators: the first flow's tables
    built, the second flow (another edge, or a longer block) gives its closed form: in the
    braking region past an edge at 1, still free at x = 1.5 with the edge at 2."""
    monkeypatch.setattr(integrate, "_TABLES", {})
    for edge, k in zip(edges, points, strict=True):
        z, region = _free_flow(edge, k).flow(np.array([0.0, 1.0, 1.0]), 0, 1.5)
        if edge == 1.0:  # 1 s free, then 0.5 s braking at 0.5 m/s^2
            assert region == 1
            assert z[0] == pytest.approx(1.0 + 0.5 - 0.0625, rel=1e-12)
        else:
            assert region == 0
            assert z[0] == pytest.approx(1.5, rel=1e-12) and z[1] == pytest.approx(1.0)


# tests/conftest.py empties the caches before each test: the second of these two tests
# builds the plant the first one built, and still computes its tables (under mutmut, a
# mutant of the table code would otherwise never run in a process forked after the clean
# run). In file order, as pytest runs them.


def test_conftest_order_first_builds_the_default_plant() -> None:
    cfg = _cfg()
    make_plant(cfg.rig, cfg.encoder)
    assert integrate._TABLES


def test_conftest_order_second_builds_the_same_plant_from_nothing(monkeypatch) -> None:
    built = []
    real = PiecewiseAffineFlow._build
    monkeypatch.setattr(
        PiecewiseAffineFlow, "_build", lambda self, nxt: built.append(1) or real(self, nxt)
    )
    cfg = _cfg()
    make_plant(cfg.rig, cfg.encoder)
    assert built == [1]
