"""Config loading: every shipped file validates; bad input names key, value and what is allowed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hil.config import CONFIG_DIR, config_to_dict, load_config, parse_config
from hil.schema import ConfigError

SHIPPED = sorted(CONFIG_DIR.glob("*.yaml"))


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=60
    )


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_configs_validate_and_round_trip(path: Path) -> None:
    cfg = load_config(path)
    again = parse_config(config_to_dict(cfg))
    assert again == cfg


def test_there_are_shipped_configs() -> None:
    assert len(SHIPPED) >= 3


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_typo_key_is_named_with_suggestion(tmp_path: Path) -> None:
    p = _write(tmp_path, {"controller": {"type": "pidk", "memory_lenght": 5}})
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "controller.memory_lenght" in msg and "memory_length" in msg and str(p) in msg


def test_negative_period_names_range(tmp_path: Path) -> None:
    p = _write(tmp_path, {"timing": {"period_s": -0.001}})
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert e.value.key_path == "timing.period_s"
    assert "> 0" in str(e.value) and "-0.001" in str(e.value)


def test_bad_tag_and_literal(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"controller\.type.*did you mean 'fopi'"):
        parse_config({"controller": {"type": "fopii"}})
    with pytest.raises(ConfigError, match=r"timing\.cycle_mode.*'immediate', 'synchronous'"):
        parse_config({"timing": {"cycle_mode": "sync"}})


def test_type_errors_and_cross_field_checks() -> None:
    with pytest.raises(ConfigError, match=r"bus\.node_id.*<= 15"):
        parse_config({"bus": {"node_id": 16}})
    with pytest.raises(ConfigError, match=r"bus\.bitrate.*integer"):
        parse_config({"bus": {"bitrate": "fast"}})
    with pytest.raises(ConfigError, match=r"limits\.output_min"):
        parse_config({"limits": {"output_max": 1.0, "output_min": 2.0}})
    with pytest.raises(ConfigError, match=r"setpoint\.steps\[1\].*ascending"):
        parse_config({"setpoint": {"steps": [[0, 1], [0, 2]]}})
    with pytest.raises(ConfigError, match=r"timing\.computation_delay_s.*never silently zero"):
        parse_config({"timing": {"cycle_mode": "immediate", "plant_clock": "lockstep"}})
    with pytest.raises(ConfigError, match=r"rig\.model\.jm.*> 0"):
        parse_config(
            {
                "timing": {"cycle_mode": "synchronous"},
                "rig": {"model": {"type": "three_inertia", "jm": 0}},
            }
        )


def test_yaml_safe_load_only(tmp_path: Path) -> None:
    p = tmp_path / "evil.yaml"
    p.write_text("name: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_cli_check_exit_codes(tmp_path: Path) -> None:
    ok = _hil("config", "check", str(SHIPPED[0]), "--json")
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["schema_version"] == 1
    bad = _write(tmp_path, {"timing": {"perod_s": 0.001}})
    r = _hil("config", "check", str(bad))
    assert r.returncode == 2
    assert "timing.perod_s" in r.stderr and "period_s" in r.stderr and "Traceback" not in r.stderr
    neg = _write(tmp_path, {"timing": {"period_s": -1}})
    r = _hil("config", "check", str(neg))
    assert r.returncode == 2 and "timing.period_s" in r.stderr and "> 0" in r.stderr
    missing = _hil("config", "check", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr


def test_readme_config_reference_is_current() -> None:
    from hil.commands.config import reference_markdown

    readme = (CONFIG_DIR.parent / "README.md").read_text()
    start = readme.index("<!-- config-reference:start -->") + len(
        "<!-- config-reference:start -->\n"
    )
    end = readme.index("<!-- config-reference:end -->")
    assert readme[start:end] == reference_markdown(), (
        "README config reference is stale: run `hil config reference`"
    )


def test_a_bare_shipped_name_loads_the_shipped_config(tmp_path, monkeypatch) -> None:
    from hil.config import CONFIG_DIR, config_to_dict, load_config

    monkeypatch.chdir(tmp_path)
    shipped = config_to_dict(load_config(CONFIG_DIR / "dulf_dc_motor.yaml"))
    assert config_to_dict(load_config("dulf_dc_motor")) == shipped
    assert config_to_dict(load_config("dulf_dc_motor.yaml")) == shipped
    # a local file of that name wins, and a folder is never redirected to the shipped ones
    local = (CONFIG_DIR / "dulf_dc_motor.yaml").read_text().replace("name:", "name: local #", 1)
    (tmp_path / "dulf_dc_motor.yaml").write_text(local)
    assert config_to_dict(load_config("dulf_dc_motor.yaml")) != shipped
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "sub" / "ma_hori_stable.yaml")
