"""The bitrate in effect on a real vcan0: netlink says it has none, so the check is nominal."""

from __future__ import annotations

import subprocess
from types import SimpleNamespace

from drivers.bus import (
    NOMINAL_BITRATE,
    BitrateInEffect,
    LinkBitrate,
    RequestedBitrate,
    bitrate_in_effect,
    open_bus_from,
    parse_link_bitrate,
    socketcan_bitrate,
)
from drivers.protocol import Protocol
from hil.config import DEFAULT_CONFIG, load_config
from hil.daemon.busload import checked_bus_load
from tests.test_bitrate import VCAN0_IP_JSON


def test_the_bitrate_on_vcan0_is_reported_as_nominal(vcan_channel: str) -> None:
    raw = subprocess.run(
        ["ip", "-details", "-json", "link", "show", "dev", vcan_channel],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    ).stdout
    print(f"ip -details -json link show dev {vcan_channel}: {raw.strip()}")  # the host test's copy
    link = parse_link_bitrate(raw)
    assert link == parse_link_bitrate(VCAN0_IP_JSON) == LinkBitrate("vcan", None, None)
    section = SimpleNamespace(
        interface="socketcan", channel=vcan_channel, bitrate=None, context=None
    )
    bus = open_bus_from(section)
    try:
        unset = bitrate_in_effect(bus, RequestedBitrate(None, "nothing set"))  # asks netlink itself
    finally:
        bus.shutdown()
    why = f"{vcan_channel} has no bitrate"
    assert unset == BitrateInEffect(NOMINAL_BITRATE, f"nominal: {why}", nominal=True)
    asked = socketcan_bitrate(RequestedBitrate(500_000, "-b/--bitrate"), vcan_channel, link)
    assert asked == BitrateInEffect(500_000, f"nominal from -b/--bitrate: {why}", nominal=True)
    load = checked_bus_load(load_config(DEFAULT_CONFIG), Protocol(), unset)
    assert f"of 1 Mbit/s (nominal: {why})" in load.describe()
