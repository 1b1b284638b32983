"""The bus load of the daemon's plan, and the one check that refuses a plan above the limit.

``hil sim``, ``hil run`` and :class:`~hil.daemon.loop.ControlLoop` all call
:func:`checked_bus_load`, so the rule and its message live here only.
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def describe(self) -> str:
        return (
            f"{self.frames_per_cycle} frames per {self.period_s * 1e3:g} ms cycle at "
            f"{self.bitrate} bit/s: bus load {self.load * 100:.1f} % "
            f"({self.load_worst * 100:.1f} % with worst-case bit stuffing)"
        )


def bus_load(protocol: Protocol, period_s: float, bitrate: int) -> BusLoad:
    """The bus load of one node's cycle at ``bitrate``."""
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


def checked_bus_load(cfg, protocol: Protocol, bitrate: int | None = None) -> BusLoad:
    """``cfg``'s plan at ``bitrate`` (default ``bus.bitrate``), refused above the limit."""
    load = bus_load(protocol, cfg.timing.period_s, bitrate or cfg.bus.bitrate)
    check_bus_load(load, cfg.bus.max_bus_load)
    return load
