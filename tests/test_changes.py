"""hil/daemon/changes.py: which run-time changes `hil ctl set` and `reload` accept.

The rules (docs/ctl.md, "Changes at run time"): `set` changes the controller's parameters
and anti-windup and may only tighten a limit; `reload` may also loosen limits and change the
setpoint, but not what the run was built on (bus, timing, rig, encoder, logging). A refused
change names the key and leaves the running config as it was.
"""

from __future__ import annotations

import pytest
import yaml

from hil.config import config_to_dict, load_config
from hil.daemon.changes import FIXED_SECTIONS, apply_reload, apply_set
from hil.schema import ConfigError
from tests.test_supervisor import STABLE


@pytest.fixture
def cfg():
    return load_config(STABLE)


def test_set_changes_a_gain_and_says_which_keys_changed(cfg):
    new, changed = apply_set(cfg, {"controller.kp": 0.4, "controller.ki": cfg.controller.ki})
    assert changed == ["controller.kp"] and new.controller.kp == 0.4
    assert cfg.controller.kp != 0.4  # the running config object is untouched


@pytest.mark.parametrize(
    "key, value, tighter",
    [
        ("limits.output_max", 3.0, True),
        ("limits.output_max", 5.0, False),
        ("limits.rate_limit_per_s", 1000.0, True),  # none -> a limit is tighter
        ("limits.speed_trip_rad_s", 300.0, True),
        ("limits.stall_s", 1.0, True),
    ],
)
def test_set_may_only_tighten_a_limit(cfg, key, value, tighter):
    if tighter:
        new, changed = apply_set(cfg, {key: value})
        assert changed == [key]
    else:
        with pytest.raises(ConfigError) as exc:
            apply_set(cfg, {key: value})
        assert exc.value.key_path == key and "only tighten" in str(exc.value)


@pytest.mark.parametrize(
    "key", ["timing.period_s", "rig.drive.limit", "bus.node_id", "controller.type", "nope.x"]
)
def test_set_refuses_what_it_may_not_change_naming_the_key(cfg, key):
    with pytest.raises(ConfigError) as exc:
        apply_set(cfg, {key: 1})
    assert exc.value.key_path == key


def test_set_validates_like_the_loader(cfg):
    with pytest.raises(ConfigError) as exc:
        apply_set(cfg, {"controller.kp": "fast"})
    assert "kp" in str(exc.value)


def test_reload_may_loosen_a_limit_and_change_the_setpoint(cfg):
    d = config_to_dict(cfg)
    d["limits"]["output_max"] = cfg.limits.output_max * 2
    d["setpoint"]["steps"] = [[0.0, 20.0]]
    new, changed = apply_reload(cfg, yaml.safe_dump(d), "new.yaml")
    assert set(changed) == {"limits.output_max", "setpoint.steps"}
    assert new.limits.output_max == cfg.limits.output_max * 2


@pytest.mark.parametrize(
    "key",
    [
        "bus.node_id",
        "timing.max_missed_cycles",
        "rig.watchdog_s",
        "encoder.counter_bits",
        "logging.flush_interval_s",
    ],
)
def test_reload_refuses_a_change_to_what_the_run_was_built_on(cfg, key):
    assert key.split(".")[0] in FIXED_SECTIONS
    d = config_to_dict(cfg)
    section, leaf = key.split(".")
    old = d[section][leaf]
    d[section][leaf] = {"bus.node_id": 2, "encoder.counter_bits": 24}.get(key, old * 2)
    assert d[section][leaf] != old
    with pytest.raises(ConfigError) as exc:
        apply_reload(cfg, yaml.safe_dump(d), "new.yaml")
    assert exc.value.key_path == key and "restart" in str(exc.value)


def test_reload_of_a_bad_file_names_the_file(cfg):
    with pytest.raises(ConfigError) as exc:
        apply_reload(cfg, "timing: [1, 2", "bad.yaml")
    assert "bad.yaml" in str(exc.value)
