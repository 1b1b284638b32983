"""Run-time config changes: which ``hil ctl set`` and ``hil ctl reload`` may make.

Pure: a running config and a request in, a new validated config (or a ConfigError naming
the key) out. ``set`` changes the controller's parameters and anti-windup, and may only
tighten a limit; ``reload`` (a reviewed config file) may also loosen limits and change the
setpoint and the operation settings, but what the run was built on (bus, timing, rig,
encoder, logging) needs a restart (docs/ctl.md, "Changes at run time").
"""

from __future__ import annotations

from typing import Any

from hil.config import ExperimentConfig, config_to_dict, load_yaml, parse_config
from hil.schema import ConfigError

#: sections a reload may not change (the run was built on them)
FIXED_SECTIONS = ("schema_version", "bus", "timing", "rig", "encoder", "logging")
#: limits a ``set`` may change, and which way is tighter (+1: a smaller value; -1: larger)
TIGHTER = {
    "limits.output_max": +1,
    "limits.output_min": -1,
    "limits.rate_limit_per_s": +1,
    "limits.speed_max_rad_s": +1,
    "limits.speed_trip_rad_s": +1,
    "limits.following_error_rad_s": +1,
    "limits.following_error_s": +1,
    "limits.stall_s": +1,
}


def apply_set(cfg: ExperimentConfig, values: dict[str, Any]) -> tuple[ExperimentConfig, list[str]]:
    """``cfg`` with ``values`` (dotted keys) set; the keys that changed."""
    data = config_to_dict(cfg)
    changed = []
    for key, value in values.items():
        _check_settable(key, value, data)
        node, leaf = _parent(data, key)
        if node.get(leaf) != value:
            node[leaf] = value
            changed.append(key)
    return parse_config(data, "hil ctl set"), changed


def apply_reload(
    cfg: ExperimentConfig, text: str, source: str
) -> tuple[ExperimentConfig, list[str]]:
    """The config in ``text`` if only what may change at run time differs; the changed keys."""
    try:
        new = parse_config(load_yaml(text), source)
    except ConfigError as exc:
        raise exc.with_file(source) from None
    old_d, new_d = config_to_dict(cfg), config_to_dict(new)
    changed = _diff(old_d, new_d, "")
    fixed = [k for k in changed if k.split(".")[0] in FIXED_SECTIONS]
    if fixed:
        raise ConfigError(
            fixed[0],
            _get(new_d, fixed[0]),
            f"cannot change while running (was {_get(old_d, fixed[0])!r}; "
            f"{', '.join(FIXED_SECTIONS)} need a restart)",
            source,
        )
    return new, changed


def _check_settable(key: str, value: Any, data: dict) -> None:
    head = key.split(".")[0]
    if key == "controller.type":
        raise ConfigError(key, value, "cannot be set: reload a config with the new law")
    if head == "controller" or key.startswith("limits.anti_windup."):
        _parent(data, key)  # the key must exist
        return
    if key in TIGHTER:
        old = _get(data, key)
        if not _is_tighter(old, value, TIGHTER[key]):
            raise ConfigError(
                key, value, f"may only tighten the limit (now {old!r}); reload a config to loosen"
            )
        return
    raise ConfigError(
        key,
        value,
        "is not settable at run time: controller.*, limits.anti_windup.* and tighter "
        f"{', '.join(sorted(TIGHTER))}; reload a config for the rest",
    )


def _is_tighter(old: Any, new: Any, sense: int) -> bool:
    if not isinstance(new, int | float) or isinstance(new, bool):
        return False
    if old is None:  # no limit -> a limit
        return True
    return new <= old if sense > 0 else new >= old


def _parent(data: dict, key: str) -> tuple[dict, str]:
    *parents, leaf = key.split(".")
    node = data
    for p in parents:
        child = node.get(p) if isinstance(node, dict) else None
        if not isinstance(child, dict):
            raise ConfigError(key, None, "is not a key of the running config")
        node = child
    if leaf not in node:
        raise ConfigError(key, None, f"is not a key of the running config ({', '.join(node)})")
    return node, leaf


def _get(data: dict, key: str) -> Any:
    node: Any = data
    for p in key.split("."):
        node = node.get(p) if isinstance(node, dict) else None
    return node


def _diff(a: Any, b: Any, prefix: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]
