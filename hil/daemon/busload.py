"""The bus load of the daemon's plan, and the one check that refuses a plan above the limit.

``hil sim``, ``hil run`` and :class:`~hil.daemon.loop.ControlLoop` all call
:func:`checked_bus_load`, so the rule and its message live here only. The load is computed at
the bitrate in effect (:func:`drivers.bus.bitrate_in_effect`: SocketCAN's own, the one
passed, or a nominal one on a bus without a bitrate), and the message says which.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.bus import (
    NOTHING_SET,
    BitrateError,
    BitrateInEffect,
    RequestedBitrate,
    checked_bitrate,
    nominal_bitrate,
    requested_bitrate,
)
from drivers.protocol import COMMAND, DAEMON_HEARTBEAT, ENCODER, HEARTBEAT, SYNC, Protocol
from hil.schema import ConfigError

#: the frames of one control cycle
CYCLE_FRAMES = (SYNC, ENCODER, COMMAND)
#: the periodic frames beside them, at the DBC's GenMsgCycleTime
HEARTBEAT_FRAMES = (DAEMON_HEARTBEAT, HEARTBEAT)


def frame_bits(dlc: int, *, worst_case_stuffing: bool) -> int:
    """Bits on the wire of one classic standard-id data frame, interframe space included.

    44 bits of frame (SOF, 11-bit id, RTR, IDE, r0, DLC, CRC, delimiters, ACK, EOF) + 8*dlc
    + 3 interframe bits; bit stuffing adds at most one bit per 4 of the 34 + 8*dlc stuffed
    bits (SOF to CRC).
    """
    bits = 47 + 8 * dlc
    if worst_case_stuffing:
        bits += (34 + 8 * dlc - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """The plan's share of the bus: SYNC + ENCODER + COMMAND per cycle, heartbeats both ways."""

    frames_per_cycle: int
    bits_per_cycle: int
    bits_per_cycle_worst: int
    load: float  # without stuffing
    load_worst: float  # worst-case bit stuffing
    bitrate: int
    period_s: float
    bitrate_source: str = ""  # BitrateInEffect.source: where the bitrate came from

    def describe(self) -> str:
        source = f" ({self.bitrate_source})" if self.bitrate_source else ""
        return (
            f"{self.frames_per_cycle} frames per {self.period_s * 1e3:g} ms cycle: bus load "
            f"{self.load * 100:.1f} % of {format_bitrate(self.bitrate)}{source}, "
            f"{self.load_worst * 100:.1f} % with worst-case bit stuffing"
        )


def format_bitrate(bitrate: int) -> str:
    """1 Mbit/s, 500 kbit/s, 83333 bit/s: the units a CAN bitrate is spoken of in."""
    if bitrate % 1_000_000 == 0:
        return f"{bitrate // 1_000_000} Mbit/s"
    if bitrate % 1000 == 0:
        return f"{bitrate // 1000} kbit/s"
    return f"{bitrate} bit/s"


def bus_load(protocol: Protocol, period_s: float, bitrate: int, source: str = "") -> BusLoad:
    """The bus load of one node's cycle at ``bitrate`` (``source``: where it came from)."""
    dlc = {name: c.length for name, c in protocol.codecs.items()}

    def bits(worst: bool) -> float:
        b = sum(frame_bits(dlc[m], worst_case_stuffing=worst) for m in CYCLE_FRAMES)
        return b + sum(
            period_s / protocol.cycle_time_s(m) * frame_bits(dlc[m], worst_case_stuffing=worst)
            for m in HEARTBEAT_FRAMES
        )

    nominal, worst = bits(False), bits(True)
    wire = bitrate * period_s
    return BusLoad(
        len(CYCLE_FRAMES),
        round(nominal),
        round(worst),
        nominal / wire,
        worst / wire,
        bitrate,
        period_s,
        source,
    )


def check_bus_load(load: BusLoad, max_bus_load: float) -> None:
    """Refuse (ConfigError, exit 2) a plan above ``bus.max_bus_load`` (worst-case stuffing)."""
    if load.load_worst > max_bus_load:
        raise ConfigError(
            "bus.max_bus_load",
            max_bus_load,
            f"is below the plan's load: {load.describe()}; lengthen timing.period_s, "
            "raise the bitrate or bus.max_bus_load",
        )


def checked_bus_load(
    cfg, protocol: Protocol, bitrate: BitrateInEffect | int | None = None
) -> BusLoad:
    """``cfg``'s plan at the bitrate in effect, refused above the limit.

    ``bitrate``: :func:`drivers.bus.bitrate_in_effect`'s answer for the opened bus; an int is
    a bitrate passed as it is; None (``hil sim``'s in-process bus) the nominal ``bus.bitrate``,
    or 1 Mbit/s if that is not set.
    """
    effective = bitrate_for_check(cfg, bitrate)
    load = bus_load(protocol, cfg.timing.period_s, effective.bitrate, effective.source)
    check_bus_load(load, cfg.bus.max_bus_load)
    return load


def bitrate_for_check(cfg, bitrate: BitrateInEffect | int | None) -> BitrateInEffect:
    """What :func:`checked_bus_load` computes at (a bad int is a ConfigError, exit 2)."""
    if isinstance(bitrate, BitrateInEffect):
        return bitrate
    if bitrate is not None:
        try:
            return BitrateInEffect(checked_bitrate(bitrate, "bitrate"), "")
        except BitrateError as exc:
            raise ConfigError(exc.name, exc.value, exc.allowed) from None
    configured = cfg.bus.bitrate
    return nominal_bitrate(
        RequestedBitrate(configured, "bus.bitrate")
        if configured is not None
        else RequestedBitrate(None, NOTHING_SET)
    )


def checked_requested_bitrate(bus_cfg, namespace=None) -> RequestedBitrate:
    """:func:`drivers.bus.requested_bitrate` with a bad value as a ConfigError (exit 2).

    For ``hil run`` before it opens anything: the source is named (``-b/--bitrate``,
    ``bus.bitrate``, ``CAN_BITRATE``, a python-can config file) with what is allowed.
    """
    try:
        return requested_bitrate(bus_cfg, namespace)
    except BitrateError as exc:
        raise ConfigError(exc.name, exc.value, exc.allowed) from None
