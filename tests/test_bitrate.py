"""The bitrate the python-can way, and the bus-load check at the bitrate in effect.

The order (``-b``, ``bus.bitrate``, ``CAN_BITRATE``, python-can's config file) is checked
against python-can itself: what ``can.Bus`` hands the interface class (a recording class in
place of the virtual one) and ``can.util.load_config``'s merge, with real config files in a
temporary ``$HOME`` and the environment set per test. Netlink's answer is parsed from real
``ip -details -json`` output: vcan0's captured in the test VM, ``lo``'s from this host, and a
CAN controller's written in iproute2's documented JSON (iplink_can.c's keys; no controller
here to capture one from).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import fields
from pathlib import Path
from types import SimpleNamespace

import can
import can.interface
import can.util
import pytest

from drivers.bus import (
    MAX_CLASSIC_BITRATE,
    NOMINAL_BITRATE,
    BitrateError,
    BitrateInEffect,
    LinkBitrate,
    RequestedBitrate,
    add_bus_arguments,
    bitrate_in_effect,
    bus_kwargs_from,
    checked_bitrate,
    open_bus_from,
    parse_link_bitrate,
    read_link_bitrate,
    requested_bitrate,
    socketcan_bitrate,
)
from drivers.protocol import Protocol
from hil.config import DEFAULT_CONFIG, BusConfig, config_to_dict, load_config, parse_config
from hil.daemon.busload import (
    bus_load,
    checked_bus_load,
    checked_requested_bitrate,
    format_bitrate,
)
from hil.schema import ConfigError

ROOT = Path(__file__).resolve().parents[1]
PROTO = Protocol()

#: `ip -details -json link show dev vcan0` as printed in the vcan suite's VM (Debian's kernel
#: 6.1.0, iproute2 6.1.0), captured by tests/vcan/test_bitrate_vcan.py, which prints it and
#: checks that the live answer parses the same
VCAN0_IP_JSON = (
    '[{"ifindex":2,"ifname":"vcan0","flags":["NOARP","UP","LOWER_UP"],"mtu":72,'
    '"qdisc":"noqueue","operstate":"UNKNOWN","linkmode":"DEFAULT","group":"default",'
    '"txqlen":1000,"link_type":"can","promiscuity":0,"allmulti":0,"min_mtu":0,"max_mtu":0,'
    '"linkinfo":{"info_kind":"vcan"},"num_tx_queues":1,"num_rx_queues":1,'
    '"gso_max_size":65536,"gso_max_segs":65535,"tso_max_size":65536,"tso_max_segs":65535,'
    '"gro_max_size":65536}]'
)


def can0_ip_json(bitrate: int | None, state: str = "ERROR-ACTIVE") -> str:
    """A CAN controller as iproute2 prints it (ip/iplink_can.c, can_print_opt): ``state``,
    ``berr_counter``, ``restart_ms``, then ``bittiming`` only when a bitrate is set (the
    kernel's can_fill_info puts IFLA_CAN_BITTIMING only then), ``bittiming_const``, ``clock``.
    """
    data: dict = {
        "ctrlmode_supported": ["LOOPBACK", "LISTEN-ONLY", "BERR-REPORTING", "ONE-SHOT"],
        "state": state,
        "berr_counter": {"tx": 0, "rx": 0},
        "restart_ms": 100,
    }
    if bitrate is not None:
        data["bittiming"] = {
            "bitrate": bitrate,
            "sample_point": "0.875",
            "tq": 125,
            "prop_seg": 6,
            "phase_seg1": 7,
            "phase_seg2": 2,
            "sjw": 1,
            "brp": 6,
        }
    data["bittiming_const"] = {
        "name": "gs_usb",
        "tseg1": {"min": 1, "max": 16},
        "tseg2": {"min": 1, "max": 8},
        "sjw": {"min": 1, "max": 4},
        "brp": {"min": 1, "max": 1024},
        "brp_inc": 1,
    }
    data["clock"] = 48_000_000
    link = {
        "ifindex": 4,
        "ifname": "can0",
        "flags": ["NOARP", "UP", "LOWER_UP", "ECHO"],
        "mtu": 16,
        "qdisc": "pfifo_fast",
        "operstate": "UP",
        "link_type": "can",
        "linkinfo": {"info_kind": "can", "info_data": data},
        "num_tx_queues": 1,
        "num_rx_queues": 1,
    }
    return json.dumps([link], separators=(",", ":"))


# ---- python-can's sources, isolated per test -------------------------------------------


@pytest.fixture
def pycan_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No CAN_* variables, ``$HOME`` in tmp_path (python-can's ~/can.conf, ~/.canrc), no
    /etc/can.conf (the host's own is not the test's), an empty ``can.rc``; returns $HOME."""
    for key in list(os.environ):
        if key.startswith("CAN_"):
            monkeypatch.delenv(key)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(
        can.util, "CONFIG_FILES", [p for p in can.util.CONFIG_FILES if p.startswith("~")]
    )
    monkeypatch.setattr(can, "rc", {})
    return tmp_path


class RecordingBus(can.BusABC):
    """Stands in for the interface class: keeps the kwargs ``can.Bus`` hands it."""

    def __init__(self, channel=None, **kwargs):
        self.kwargs = kwargs
        self.channel_info = "recording"
        super().__init__(channel=channel)

    def send(self, msg, timeout=None) -> None:
        pass

    def _recv_internal(self, timeout):
        return None, False


@pytest.fixture
def recording(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(can.interface, "_get_class_for_interface", lambda name: RecordingBus)


def section(bitrate: int | None = None, context: str | None = None) -> SimpleNamespace:
    return SimpleNamespace(interface="virtual", channel="ch", bitrate=bitrate, context=context)


def cli(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return parser.parse_args(list(argv))


def write_can_conf(home: Path, name: str, text: str) -> None:
    (home / name).write_text(text, encoding="utf-8")


def python_can_bitrate(bus_cfg, ns) -> object:
    """python-can's own merge of the same sources (can.util.load_config), for comparison."""
    kwargs = bus_kwargs_from(
        interface=bus_cfg.interface,
        channel=bus_cfg.channel,
        bitrate=bus_cfg.bitrate,
        namespace=ns,
    )
    return can.util.load_config(config=kwargs, context=bus_cfg.context).get("bitrate")


def test_the_order_each_source_in_turn(pycan_env: Path, monkeypatch, recording) -> None:
    """-b, then bus.bitrate, then CAN_BITRATE, then the config file: the highest set wins."""
    write_can_conf(pycan_env, "can.conf", "[default]\nbitrate = 800000\n")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    steps = [
        (cli("-b", "125000"), section(250_000), 125_000, "-b/--bitrate"),
        (cli(), section(250_000), 250_000, "bus.bitrate"),
        (cli(), section(None), 500_000, "CAN_BITRATE"),
    ]
    for ns, cfg, want, source in steps:
        got = requested_bitrate(cfg, ns)
        assert (got.bitrate, got.source) == (want, source)
        assert python_can_bitrate(cfg, ns) == want
        assert open_bus_from(cfg, ns).kwargs["bitrate"] == want  # what the interface receives
    monkeypatch.delenv("CAN_BITRATE")
    got = requested_bitrate(section(None), cli())
    assert got.bitrate == 800_000 and got.source.startswith("python-can config file ~/can.conf")
    assert python_can_bitrate(section(None), cli()) == 800_000
    assert open_bus_from(section(None), cli()).kwargs["bitrate"] == 800_000


def test_nothing_set_passes_no_bitrate(pycan_env: Path, recording) -> None:
    assert requested_bitrate(section(None), cli()) == RequestedBitrate(None, "nothing set")
    assert "bitrate" not in open_bus_from(section(None), cli()).kwargs
    assert BusConfig().bitrate is None  # the config's default is "not set"
    assert load_config(DEFAULT_CONFIG).bus.bitrate is None


def test_the_default_config_no_longer_hides_can_bitrate(pycan_env: Path, monkeypatch, recording):
    """Today's bug: bus.bitrate defaulted to 1 Mbit/s and always won over CAN_BITRATE."""
    monkeypatch.setenv("CAN_BITRATE", "500000")
    bus_cfg = load_config(DEFAULT_CONFIG).bus
    ns = cli("-i", "virtual", "-c", "ch")
    assert open_bus_from(bus_cfg, ns).kwargs["bitrate"] == 500_000
    assert requested_bitrate(bus_cfg, ns) == RequestedBitrate(500_000, "CAN_BITRATE")


def test_contexts_environment_and_files_in_python_cans_order(pycan_env: Path, monkeypatch):
    """CAN_BITRATE_<ctx> > CAN_BITRATE > [ctx] > [default]; ~/.canrc read after ~/can.conf."""
    write_can_conf(pycan_env, "can.conf", "[default]\nbitrate = 100000\n[lab]\nbitrate = 200000\n")
    write_can_conf(pycan_env, ".canrc", "[default]\nbitrate = 300000\n")
    monkeypatch.setenv("CAN_BITRATE_lab", "400000")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    cases = [
        (section(context="lab"), 400_000, "CAN_BITRATE_lab"),
        (section(), 500_000, "CAN_BITRATE"),
    ]
    for cfg, want, source in cases:
        assert requested_bitrate(cfg) == RequestedBitrate(want, source)
        assert python_can_bitrate(cfg, None) == want
    monkeypatch.delenv("CAN_BITRATE_lab")
    monkeypatch.delenv("CAN_BITRATE")
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"bitrate": 250000}))
    assert requested_bitrate(section()) == RequestedBitrate(250_000, "CAN_CONFIG bitrate")
    monkeypatch.delenv("CAN_CONFIG")
    lab = requested_bitrate(section(context="lab"))
    assert lab.bitrate == 200_000 == python_can_bitrate(section(context="lab"), None)
    assert "~/can.conf [lab]" in lab.source
    default = requested_bitrate(section())
    assert default.bitrate == 300_000 == python_can_bitrate(section(), None)
    assert "~/.canrc [default]" in default.source


def test_bus_kwargs_and_timing_count_as_the_command_line(pycan_env: Path, monkeypatch) -> None:
    ns = cli("-b", "125000", "--bus-kwargs", "bitrate=250000")
    assert requested_bitrate(section(500_000), ns) == RequestedBitrate(
        250_000, "--bus-kwargs bitrate"
    )
    assert python_can_bitrate(section(500_000), ns) == 250_000
    timing = cli(
        "--timing", "f_clock=8000000", "brp=2", "tseg1=5", "tseg2=2", "sjw=2", "nof_samples=1"
    )
    # f_clock / (brp * (1 sync + tseg1 + tseg2)) = 8 MHz / (2 * 8)
    assert requested_bitrate(section(250_000), timing) == RequestedBitrate(500_000, "--timing")
    ignore = cli("--bus-kwargs", "ignore_config=True")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    assert requested_bitrate(section(), ignore).bitrate is None


# ---- bad values --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "value", ["-5", "0", "1000001", "1.5", "1e6", "abc", "", " 500000", -5, 0, 2.5e5, True]
)
def test_a_nonsensical_bitrate_is_refused(value) -> None:
    with pytest.raises(BitrateError) as exc:
        checked_bitrate(value, "the-source")
    assert exc.value.name == "the-source" and exc.value.value == value
    assert str(MAX_CLASSIC_BITRATE) in exc.value.allowed


@pytest.mark.parametrize("value", ["1", "500000", "1000000", 125_000, MAX_CLASSIC_BITRATE])
def test_a_bitrate_is_read_as_python_can_reads_it(value) -> None:
    assert checked_bitrate(value, "x") == int(value) == can.util.cast_from_string(str(value))


def test_the_configs_bitrate_bound_is_classic_cans() -> None:
    meta = next(f for f in fields(BusConfig) if f.name == "bitrate").metadata
    assert meta["le"] == MAX_CLASSIC_BITRATE and meta["gt"] == 0


def _hil(*args: str, env: dict | None = None, cwd: Path | None = None):
    return subprocess.run(
        [sys.executable, "-m", "hil", *args],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        cwd=cwd,
    )


@pytest.mark.parametrize("value", ["-5", "0", "1000001", "1.5", "abc"])
def test_hil_run_refuses_a_bad_b_before_opening_anything(tmp_path: Path, value: str) -> None:
    logs = tmp_path / "logs"
    r = _hil(
        "run",
        str(DEFAULT_CONFIG),
        "-i",
        "virtual",
        "-c",
        "ch",
        f"--bitrate={value}",
        "--log-dir",
        str(logs),
        cwd=tmp_path,
    )
    assert r.returncode == 2, r.stderr
    assert "-b/--bitrate" in r.stderr and repr(value) in r.stderr
    assert "1 to 1000000" in r.stderr and "Traceback" not in r.stderr
    assert not logs.exists() and list(tmp_path.iterdir()) == []


def _env(home: Path, **extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    return {**env, "HOME": str(home), **extra}


def test_hil_run_refuses_a_bad_can_bitrate_before_opening_a_log(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    r = _hil(
        "run",
        str(DEFAULT_CONFIG),
        "-i",
        "virtual",
        "-c",
        "ch",
        "--dry-run",
        "--log-dir",
        str(logs),
        env=_env(tmp_path, CAN_BITRATE="abc"),
        cwd=tmp_path,
    )
    assert r.returncode == 2, r.stderr
    assert "CAN_BITRATE = 'abc'" in r.stderr and "1 to 1000000" in r.stderr
    assert not logs.exists() and list(tmp_path.iterdir()) == []


def test_hil_emulate_refuses_a_bad_config_file_bitrate(tmp_path: Path) -> None:
    write_can_conf(tmp_path, "can.conf", "[default]\nbitrate = -5\n")
    r = _hil("emulate", str(DEFAULT_CONFIG), "-i", "virtual", "-c", "ch", env=_env(tmp_path))
    assert r.returncode == 2, r.stderr
    assert "~/can.conf [default] bitrate = '-5'" in r.stderr


def test_the_hil_side_names_the_source_in_a_config_error(pycan_env: Path, monkeypatch) -> None:
    monkeypatch.setenv("CAN_BITRATE", "-5")
    with pytest.raises(ConfigError) as exc:
        checked_requested_bitrate(section())
    assert exc.value.key_path == "CAN_BITRATE" and exc.value.value == "-5"
    monkeypatch.setenv("CAN_CONFIG", "{not json")
    monkeypatch.delenv("CAN_BITRATE")
    with pytest.raises(ConfigError, match="CAN_CONFIG.*JSON object"):
        checked_requested_bitrate(section())
    with pytest.raises(ConfigError, match="bitrate"):
        checked_bus_load(load_config(DEFAULT_CONFIG), PROTO, -5)


# ---- netlink -----------------------------------------------------------------------------


def test_netlink_vcan_has_no_bitrate() -> None:
    assert parse_link_bitrate(VCAN0_IP_JSON) == LinkBitrate("vcan", None, None)


def test_netlink_a_controller_reports_its_bitrate() -> None:
    assert parse_link_bitrate(can0_ip_json(500_000)) == LinkBitrate("can", 500_000, "ERROR-ACTIVE")
    down = parse_link_bitrate(can0_ip_json(None, state="STOPPED"))
    assert down == LinkBitrate("can", None, "STOPPED")


@pytest.mark.parametrize("text", ["", "{}", "[]", "[1]", "[{}, {}]", "not json"])
def test_netlink_output_that_is_not_one_link_is_an_error(text: str) -> None:
    with pytest.raises(ValueError):
        parse_link_bitrate(text)


def test_netlink_through_ip_on_this_host() -> None:
    """The real ``ip`` on ``lo``: one link, no CAN kind, no bitrate; an unknown device fails."""
    assert read_link_bitrate("lo") == LinkBitrate(None, None, None)
    with pytest.raises(subprocess.CalledProcessError):
        read_link_bitrate("nosuchcan9")


# ---- the bitrate in effect ---------------------------------------------------------------

ASKED = RequestedBitrate(1_000_000, "-b/--bitrate")
NONE = RequestedBitrate(None, "nothing set")


def test_socketcan_the_interfaces_own_bitrate_wins_with_a_warning() -> None:
    link = parse_link_bitrate(can0_ip_json(500_000))
    got = socketcan_bitrate(ASKED, "can0", link)
    assert (got.bitrate, got.source, got.nominal) == (500_000, "can0's own (netlink)", False)
    assert got.warning is not None
    assert "-b/--bitrate asks for 1000000 bit/s but can0 runs at 500000 bit/s" in got.warning
    same = socketcan_bitrate(RequestedBitrate(500_000, "bus.bitrate"), "can0", link)
    assert same.bitrate == 500_000 and same.warning is None
    assert socketcan_bitrate(NONE, "can0", link).warning is None


def test_socketcan_vcan_is_nominal() -> None:
    vcan = parse_link_bitrate(VCAN0_IP_JSON)
    got = socketcan_bitrate(NONE, "vcan0", vcan)
    assert got == BitrateInEffect(NOMINAL_BITRATE, "nominal: vcan0 has no bitrate", nominal=True)
    cfg = socketcan_bitrate(RequestedBitrate(250_000, "bus.bitrate"), "vcan0", vcan)
    assert cfg.bitrate == 250_000 and cfg.nominal and cfg.warning is None
    assert cfg.source == "nominal from bus.bitrate: vcan0 has no bitrate"


def test_socketcan_without_a_bitrate_or_netlink_is_nominal_and_says_why() -> None:
    down = socketcan_bitrate(NONE, "can0", parse_link_bitrate(can0_ip_json(None, "STOPPED")))
    assert down.nominal and down.bitrate == NOMINAL_BITRATE
    assert "can0 reports no bitrate" in down.source and "STOPPED" in down.source
    unread = socketcan_bitrate(ASKED, "can0", None, "FileNotFoundError: ip")
    assert unread.nominal and unread.bitrate == 1_000_000 and "FileNotFoundError" in unread.source


def test_other_buses_the_one_passed_or_nominal(pycan_env: Path, recording) -> None:
    bus = open_bus_from(section(), cli("-b", "250000"))
    passed = bitrate_in_effect(bus, requested_bitrate(section(), cli("-b", "250000")))
    assert passed == BitrateInEffect(250_000, "-b/--bitrate")
    unset = bitrate_in_effect(bus, NONE)
    assert unset.nominal and unset.bitrate == NOMINAL_BITRATE and "own default" in unset.source


def test_pythoncans_virtual_bus_is_nominal() -> None:
    bus = can.Bus(interface="virtual", channel="test-bitrate-virtual")
    try:
        got = bitrate_in_effect(bus, RequestedBitrate(500_000, "CAN_BITRATE"))
    finally:
        bus.shutdown()
    assert got.nominal and got.bitrate == 500_000
    assert got.source == "nominal from CAN_BITRATE: python-can's virtual bus has no bitrate"


# ---- the bus-load check at the bitrate in effect -----------------------------------------


def test_the_load_is_computed_at_the_bitrate_in_effect() -> None:
    """Half the bitrate, twice the load; the interface's 500 kbit/s is refused at 0.6 though
    1 Mbit/s was asked for (34.6 % worst case at 1 Mbit/s, docs/daemon.md)."""
    cfg = load_config(DEFAULT_CONFIG)
    full = checked_bus_load(cfg, PROTO, BitrateInEffect(1_000_000, "can0's own (netlink)"))
    effective = socketcan_bitrate(ASKED, "can0", parse_link_bitrate(can0_ip_json(500_000)))
    with pytest.raises(ConfigError, match="bus.max_bus_load") as exc:
        checked_bus_load(cfg, PROTO, effective)
    half = bus_load(PROTO, cfg.timing.period_s, 500_000)
    assert half.load == pytest.approx(2 * full.load) and half.load_worst > 0.6
    assert "of 500 kbit/s (can0's own (netlink))" in str(exc.value)


def test_the_start_event_says_where_the_bitrate_came_from() -> None:
    cfg = load_config(DEFAULT_CONFIG)
    vcan = socketcan_bitrate(NONE, "vcan0", parse_link_bitrate(VCAN0_IP_JSON))
    load = checked_bus_load(cfg, PROTO, vcan)
    text = load.describe()
    assert f"bus load {100 * load.load:.1f} % of 1 Mbit/s (nominal: vcan0 has no bitrate)" in text
    assert f"{100 * load.load_worst:.1f} % with worst-case bit stuffing" in text
    assert load.bitrate_source == "nominal: vcan0 has no bitrate"


def test_hil_sim_and_a_plain_bitrate_use_the_configured_nominal() -> None:
    unset = checked_bus_load(load_config(DEFAULT_CONFIG), PROTO)
    assert (unset.bitrate, unset.bitrate_source) == (NOMINAL_BITRATE, "nominal")
    d = config_to_dict(load_config(DEFAULT_CONFIG))
    d["bus"]["bitrate"] = 1_000_000
    d["bus"]["max_bus_load"] = 1.0
    d["timing"]["period_s"] = 0.002  # 2 ms keeps 800 kbit/s below the limit
    cfg = parse_config(d)
    configured = checked_bus_load(cfg, PROTO)
    assert configured.bitrate_source == "nominal from bus.bitrate"
    plain = checked_bus_load(cfg, PROTO, 800_000)
    assert plain.bitrate == 800_000 and plain.load == pytest.approx(1.25 * configured.load)


@pytest.mark.parametrize(
    ("bitrate", "text"),
    [
        (1_000_000, "1 Mbit/s"),
        (500_000, "500 kbit/s"),
        (83_333, "83333 bit/s"),
        (10_000, "10 kbit/s"),
    ],
)
def test_format_bitrate(bitrate: int, text: str) -> None:
    assert format_bitrate(bitrate) == text


def test_the_control_loop_reports_the_bitrate_in_effect() -> None:
    """ControlLoop's start event is its load's describe(): the lead passes bitrate_in_effect."""
    from hil.daemon.loop import ControlLoop
    from hil.daemon.timing import SimulatedClock

    cfg = load_config(DEFAULT_CONFIG)
    bus = can.Bus(interface="virtual", channel="test-bitrate-loop")
    try:
        effective = bitrate_in_effect(bus, NONE)
        loop = ControlLoop(cfg, bus, SimulatedClock(), bitrate=effective)
    finally:
        bus.shutdown()
    assert loop.load.bitrate == NOMINAL_BITRATE
    assert "(nominal: python-can's virtual bus has no bitrate)" in loop.load.describe()
