"""What a run of the loop returns: how it ended, what it counted, its per-cycle traces."""

from __future__ import annotations

from array import array
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from hil.daemon.busload import BusLoad

#: events a run keeps in memory (a days-long daemon must not grow)
MAX_EVENTS_KEPT = 10_000


@dataclass
class LoopResult:
    """How a run ended and what it counted; the per-cycle traces feed the step metrics."""

    state: str = "starting"  # finished, stopped, fault, error
    reason: str = ""
    cycles: int = 0  # cycles run (COMMANDs sent for a SYNC)
    last_seq: int = -1
    encoder_missing: int = 0
    skipped_cycles: int = 0
    overruns: int = 0
    stale_encoder: int = 0
    saturated_cycles: int = 0
    running_cycles: int = 0
    malformed: dict[str, int] = field(default_factory=dict)
    bus: dict[str, int] = field(default_factory=dict)
    #: the last MAX_EVENTS_KEPT events (all of them are in the log)
    events: deque[tuple[str, str]] = field(default_factory=lambda: deque(maxlen=MAX_EVENTS_KEPT))
    rig_boot_counter: int | None = None
    jitter: dict = field(default_factory=dict)
    wall_s: float = 0.0
    simulated_s: float = 0.0
    bus_load: BusLoad | None = None
    t_s: array = field(default_factory=lambda: array("d"))
    reference: array = field(default_factory=lambda: array("d"))
    speed: array = field(default_factory=lambda: array("d"))
    saturated: array = field(default_factory=lambda: array("b"))
    cycle_us: array = field(default_factory=lambda: array("d"))  # wake-to-COMMAND per cycle
    lateness_us: array = field(default_factory=lambda: array("d"))  # wake - deadline

    @property
    def saturation_share(self) -> float:
        """Share of running cycles whose command was limited (daemon limit or drive bit)."""
        return self.saturated_cycles / self.running_cycles if self.running_cycles else 0.0


def describe_result(res: LoopResult) -> dict[str, Any]:
    """The JSON-able part of a result (no traces)."""
    return {
        "state": res.state,
        "reason": res.reason,
        "cycles": res.cycles,
        "last_seq": res.last_seq,
        "encoder_missing": res.encoder_missing,
        "stale_encoder": res.stale_encoder,
        "skipped_cycles": res.skipped_cycles,
        "overruns": res.overruns,
        "saturation_share": res.saturation_share,
        "malformed": res.malformed,
        "bus": res.bus,
        "rig_boot_counter": res.rig_boot_counter,
        "timing": res.jitter,
        "wall_s": res.wall_s,
        "bus_load": None
        if res.bus_load is None
        else {"nominal": res.bus_load.load, "worst_case": res.bus_load.load_worst},
    }
