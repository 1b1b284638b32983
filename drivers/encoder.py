"""Encoder conventions shared by the daemon (unwrapping, speed) and the emulator (quantising).

The papers' "8000 pulse/rev" is 8000 counts/rev unless x4 quadrature decoding is configured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class EncoderParams:
    """How encoder counts relate to the motor shaft angle."""

    pulses_per_rev: int = field(
        default=8000, metadata={"doc": "encoder lines (pulses) per revolution", "gt": 0}
    )
    quadrature: Literal[1, 2, 4] = field(
        default=1, metadata={"doc": "decoding factor: counts = pulses x quadrature"}
    )
    sign: Literal[1, -1] = field(
        default=1, metadata={"doc": "+1: positive torque/speed gives increasing counts"}
    )
    counter_bits: int = field(
        default=32, metadata={"doc": "width of the rig's counter (wraps)", "ge": 8, "le": 32}
    )
    gear_ratio: float = field(
        default=1.0, metadata={"doc": "motor revolutions per measured-shaft revolution", "gt": 0}
    )
    noise_counts: float = field(
        default=0.0, metadata={"doc": "emulator only: std of added count noise", "ge": 0}
    )
    speed_filter_s: float = field(
        default=0.0,
        metadata={"doc": "first-order speed filter time constant, 0 = none", "unit": "s", "ge": 0},
    )

    @property
    def counts_per_rev(self) -> int:
        return self.pulses_per_rev * self.quadrature

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.counts_per_rev
