"""The rig package on its own: its layering at run time (tests/test_layering.py checks each
file's imports), the lockstep-delay rule (one function, three callers), the boot counter,
its entry points' options, frames from the DBC, bus opening."""

from __future__ import annotations

import subprocess
import sys
import uuid
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest

from drivers.bus import BusOpenError, bus_kwargs_from, open_bus_from
from drivers.encoder import RIG_TIME_WRAP_US
from drivers.protocol import DAEMON_RX, ENCODER, SEQ_MODULUS, FrameDecoder, Protocol
from hil.config import load_config, parse_config
from hil.schema import ConfigError
from plant_emulator.boot import default_boot_file, next_boot_counter
from plant_emulator.delay import DELAY_KEY, check_command_delay
from plant_emulator.emulator import Emulator, EmulatorSettings
from plant_emulator.models import make_plant

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = ("hil.daemon", "hil.cli", "hil.commands")
CFG = load_config(ROOT / "configs" / "ma_hori_stable.yaml")
PROTO = Protocol()


# ---- layering -------------------------------------------------------------------------------


def test_nothing_the_rig_loads_pulls_in_the_daemon_or_the_cli() -> None:
    """Transitively, at run time: the entry point, the process and what its run imports."""
    code = (
        "import sys\n"
        "import plant_emulator.__main__, plant_emulator.process, plant_emulator.emulator\n"
        "import plant_emulator.models, plant_emulator.boot, hil.config\n"
        "from hil.mcapio import open_sink\n"
        "plant_emulator.process.build_parser().parse_args(['x.yaml'])\n"
        f"bad = [m for m in sys.modules if m.startswith({FORBIDDEN!r})]\n"
        "assert not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr


def test_exit_statuses_agree_with_the_cli() -> None:
    from hil.commands.common import EXIT_CONFIG
    from plant_emulator import process

    assert process.EXIT_CONFIG == EXIT_CONFIG == 2
    assert (process.EXIT_OK, process.EXIT_BUS_LOST) == (0, 1)


def test_hil_emulate_and_python_m_plant_emulator_have_the_same_options() -> None:
    from hil.cli import build_parser as hil_parser
    from hil.commands import emulate
    from plant_emulator import process

    def options(parser) -> list[tuple]:
        return [(tuple(a.option_strings), a.dest, a.help) for a in parser._actions]

    sub = next(a for a in hil_parser(["emulate"])._actions if a.dest == "command")
    assert options(sub.choices["emulate"]) == options(process.build_parser())
    assert emulate.run is process.run and emulate.DESCRIPTION == process.DESCRIPTION
    assert process.build_parser().prog == "python -m plant_emulator"


# ---- the lockstep command delay: one rule --------------------------------------------------

REFUSED = [
    ("immediate", "lockstep", None),
    ("immediate", "lockstep", 0.0),
    ("immediate", "lockstep", -0.001),
    ("synchronous", "lockstep", -0.001),
]
ACCEPTED = [
    ("immediate", "lockstep", 0.0005),
    ("synchronous", "lockstep", None),
    ("synchronous", "lockstep", 0.0),
    ("synchronous", "lockstep", 0.001),
    ("immediate", "realtime", None),
    ("immediate", "realtime", 0.0),
    ("synchronous", "realtime", None),
]


@pytest.mark.parametrize(("mode", "clock", "delay"), REFUSED)
def test_the_delay_rule_refuses_naming_the_key_the_value_and_what_is_allowed(
    mode, clock, delay
) -> None:
    with pytest.raises(ConfigError) as info:
        check_command_delay(mode, clock, delay)
    err = info.value
    assert isinstance(err, ValueError)  # EmulatorSettings callers catch ValueError
    assert err.key_path == DELAY_KEY == "timing.computation_delay_s"
    assert err.value == delay
    assert str(err).startswith(f"timing.computation_delay_s = {delay!r}: must be ")
    if mode == "immediate":
        assert "> 0 s in immediate mode with a lockstep plant" in str(err)
        assert "never silently zero or T" in str(err)
    else:
        assert ">= 0 s" in str(err)


@pytest.mark.parametrize(("mode", "clock", "delay"), ACCEPTED)
def test_the_delay_rule_accepts(mode, clock, delay) -> None:
    check_command_delay(mode, clock, delay)


def test_the_config_the_settings_and_from_config_give_the_one_message() -> None:
    want = (
        "timing.computation_delay_s = None: must be > 0 s in immediate mode with a lockstep "
        "plant (the command delay d is never silently zero or T)"
    )
    with pytest.raises(ConfigError) as cfg_err:
        parse_config({"timing": {"cycle_mode": "immediate", "plant_clock": "lockstep"}})
    assert str(cfg_err.value) == f"<config>: {want}"
    # a realtime config is valid; forcing the lockstep clock on it is not (T is not d)
    realtime = parse_config({"timing": {"cycle_mode": "immediate", "plant_clock": "realtime"}})
    assert realtime.command_delay_s == realtime.timing.period_s
    with pytest.raises(ConfigError) as from_cfg:
        EmulatorSettings.from_config(realtime, plant_clock="lockstep")
    assert str(from_cfg.value) == want
    EmulatorSettings.from_config(realtime)  # realtime: no delay needed
    with pytest.raises(ConfigError) as settings:
        EmulatorSettings(cycle_mode="immediate", plant_clock="lockstep", command_delay_s=0.0)
    assert str(settings.value) == want.replace("None", "0.0")


def test_a_lockstep_override_without_a_delay_exits_2_before_the_bus_is_opened(tmp_path) -> None:
    cfg = tmp_path / "rt.yaml"
    cfg.write_text("timing: {cycle_mode: immediate, plant_clock: realtime}\n")
    for argv in (["-m", "plant_emulator"], ["-m", "hil", "emulate"]):
        r = subprocess.run(
            [sys.executable, *argv, str(cfg), "--lockstep", "-i", "socketcan", "-c", "nosuchcan9"],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
        assert r.returncode == 2, r.stderr
        assert (
            f"hil emulate: config error: {cfg}: timing.computation_delay_s = None: "
            "must be > 0 s in immediate mode with a lockstep plant" in r.stderr
        )
        assert "cannot open CAN bus" not in r.stderr and "Traceback" not in r.stderr


# ---- boot counter ---------------------------------------------------------------------------


def test_the_boot_counter_counts_wraps_and_survives_a_bad_file(tmp_path) -> None:
    path = tmp_path / "state" / "boot"
    assert [next_boot_counter(path) for _ in range(3)] == [0, 1, 2]
    path.write_text("255\n")
    assert next_boot_counter(path) == 0
    path.write_text("garbage")
    assert next_boot_counter(path) == 0
    path.write_text("6\n")
    assert next_boot_counter(path, modulus=7) == 0
    assert PROTO.modulus("HEARTBEAT", "boot_counter") == 256


def test_an_unwritable_boot_file_is_a_warning(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert next_boot_counter(blocker / "boot") == 0
    assert "warning: cannot store the boot counter" in capsys.readouterr().err


def test_the_default_boot_file_follows_xdg_state_home(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert default_boot_file(3) == tmp_path / "hil" / "emulator-node3.boot"
    monkeypatch.delenv("XDG_STATE_HOME")
    assert default_boot_file(1) == Path.home() / ".local/state/hil/emulator-node1.boot"


# ---- frames from the DBC --------------------------------------------------------------------


def test_encoder_frames_follow_the_dbc_and_rig_time_wraps_at_the_daemons_modulus() -> None:
    assert PROTO.modulus(ENCODER, "rig_time_us") == RIG_TIME_WRAP_US
    assert PROTO.modulus("SYNC", "seq") == SEQ_MODULUS
    settings = replace(EmulatorSettings.from_config(CFG), watchdog_s=1e9, sync_timeout_s=1e9)
    em = Emulator(settings, make_plant(CFG.rig, CFG.encoder), boot_counter=257, clock=lambda: 0)
    assert em.boot_counter == 1
    dec = FrameDecoder(PROTO, DAEMON_RX)
    period_us = round(settings.period_s * 1e6)
    seqs = [*range(SEQ_MODULUS - 70, SEQ_MODULUS), *range(10)]  # 80 ms: rig time wraps too
    for tick, seq in enumerate(seqs):
        (enc,) = [m for m in em.handle(PROTO.message("SYNC", {"seq": seq}), 0.0) if m.dlc != 2]
        assert enc.dlc == len(enc.data) == PROTO.codecs[ENCODER].length
        name, v = dec.decode(enc)
        assert name == ENCODER and v["seq"] == seq % 256
        assert v["rig_time_us"] == (tick * period_us) % RIG_TIME_WRAP_US


# ---- bus opening ----------------------------------------------------------------------------


def test_open_bus_from_a_bus_section_with_cli_overrides() -> None:
    section = SimpleNamespace(interface="nosuchbus", channel="a", bitrate=500_000, context=None)
    cli = SimpleNamespace(interface="virtual", channel=f"t-{uuid.uuid4().hex}", bus_kwargs=None)
    bus = open_bus_from(section, cli)
    try:
        assert bus.channel_info.endswith(cli.channel)
    finally:
        bus.shutdown()
    assert bus_kwargs_from(interface="nosuchbus", channel="a", bitrate=500_000) == {
        "interface": "nosuchbus",
        "channel": "a",
        "bitrate": 500_000,
    }
    with pytest.raises(BusOpenError, match="cannot open CAN bus.*nosuchbus"):
        open_bus_from(section)
