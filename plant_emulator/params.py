"""Rig parameters as plain frozen dataclasses: the `rig:` section of an experiment config.

Defaults are the papers' rigs. Field metadata (``doc``, ``unit``, bounds) feeds validation
and the config reference (see ``hil/schema.py`` for the keys). Every physical parameter has
an upper bound far beyond a bench rig, so a unit slip (g for kg, a missing exponent) is
caught at load: inertias <= 100 kg m^2 (a 1 m steel flywheel is ~20), stiffness <= 1e8
Nm/rad, damping <= 1e4 Nm s/rad, torques <= 1e4 Nm, backlash <= 180 deg, gains <= 1e5 rad/s
per unit, time constants <= 1000 s, volts <= 1000 V, watchdogs <= 60 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class ThreeInertiaParams:
    """Ma & Hori Table 1: motor -(gear mesh Kg, backlash +-delta)- gear -(shaft Ks)- load."""

    type: Literal["three_inertia"] = "three_inertia"
    jm: float = field(
        default=0.0007, metadata={"doc": "motor inertia", "unit": "kg m^2", "gt": 0, "le": 100}
    )
    jg: float = field(
        default=0.0034, metadata={"doc": "gear inertia", "unit": "kg m^2", "gt": 0, "le": 100}
    )
    jl: float = field(
        default=0.0029, metadata={"doc": "load inertia", "unit": "kg m^2", "gt": 0, "le": 100}
    )
    kg: float = field(
        default=3000.0,
        metadata={"doc": "gear mesh stiffness", "unit": "Nm/rad", "gt": 0, "le": 1e8},
    )
    ks: float = field(
        default=198.49, metadata={"doc": "shaft stiffness", "unit": "Nm/rad", "gt": 0, "le": 1e8}
    )
    backlash_deg: float = field(
        default=0.5,
        metadata={"doc": "dead-zone half width delta", "unit": "deg", "ge": 0, "le": 180},
    )
    bm: float = field(
        default=0.0,
        metadata={"doc": "viscous damping at the motor", "unit": "Nm s/rad", "ge": 0, "le": 1e4},
    )
    bg: float = field(
        default=0.0,
        metadata={"doc": "viscous damping at the gear", "unit": "Nm s/rad", "ge": 0, "le": 1e4},
    )
    bl: float = field(
        default=0.0,
        metadata={"doc": "viscous damping at the load", "unit": "Nm s/rad", "ge": 0, "le": 1e4},
    )
    cg: float = field(
        default=0.0,
        metadata={"doc": "gear mesh damping (in contact)", "unit": "Nm s/rad", "ge": 0, "le": 1e4},
    )
    cs: float = field(
        default=0.0, metadata={"doc": "shaft damping", "unit": "Nm s/rad", "ge": 0, "le": 1e4}
    )
    coulomb_nm: float = field(
        default=0.0,
        metadata={"doc": "Coulomb friction at the motor", "unit": "Nm", "ge": 0, "le": 1e4},
    )
    load_torque_nm: float = field(
        default=0.0,
        metadata={
            "doc": "constant load torque disturbance T_l",
            "unit": "Nm",
            "ge": -1e4,
            "le": 1e4,
        },
    )


@dataclass(frozen=True)
class DcMotorParams:
    """Dulf et al.: speed = k/(T s + 1) * u, u normalised (|u| <= 1) or in volts."""

    type: Literal["dc_motor"] = "dc_motor"
    gain: float = field(
        default=194.0,
        metadata={
            "doc": "steady-state speed per unit input",
            "unit": "rad/s per unit",
            "gt": 0,
            "le": 1e5,
        },
    )
    tau_s: float = field(
        default=0.06025,
        metadata={"doc": "mechanical time constant T", "unit": "s", "gt": 0, "le": 1000},
    )
    input_unit: Literal["normalised", "volts"] = field(
        default="normalised", metadata={"doc": "unit of the command"}
    )
    volts_per_unit: float = field(
        default=12.0,
        metadata={
            "doc": "volts for a normalised input of 1 (input_unit: volts)",
            "unit": "V",
            "gt": 0,
            "le": 1000,
        },
    )


@dataclass(frozen=True)
class ModularServoParams:
    """Dulf's modular servo (Inteco-style) as a physical chain: the DC motor k/(T s + 1) plus
    the modules the case study adds or removes: damping module, inertia load, backlash.

    Without backlash the modules are rigidly coupled to the motor (one inertia, first order).
    With backlash the chain is motor -(coupling: stiffness, dead zone +-backlash)- load side,
    and the load side carries the coupling disc, the inertia load and the damping module.
    Dulf et al. give no values for the modules: every default marked ASSUMED is a plausible
    guess, not a measurement; measure your rig (docs/plant.md says how) and set them.
    """

    type: Literal["modular_servo"] = "modular_servo"
    gain: float = field(
        default=194.0,
        metadata={
            "doc": "bare motor: steady-state speed per unit input",
            "unit": "rad/s per unit",
            "gt": 0,
            "le": 1e5,
        },
    )
    tau_s: float = field(
        default=0.06025,
        metadata={"doc": "bare motor: time constant T", "unit": "s", "gt": 0, "le": 1000},
    )
    input_unit: Literal["normalised", "volts"] = field(
        default="normalised", metadata={"doc": "unit of the command"}
    )
    volts_per_unit: float = field(
        default=12.0,
        metadata={
            "doc": "volts for a normalised input of 1 (input_unit: volts)",
            "unit": "V",
            "gt": 0,
            "le": 1000,
        },
    )
    motor_inertia_kg_m2: float = field(
        default=6.0e-5,
        metadata={
            "doc": "ASSUMED rotor + tachogenerator inertia J_m; sets the torque scale (viscous b_m = J_m/T)",
            "unit": "kg m^2",
            "gt": 0,
            "le": 100,
        },
    )
    damping_module: bool = field(default=False, metadata={"doc": "damping module attached"})
    damping_nm_s_rad: float = field(
        default=1.5e-4,
        metadata={
            "doc": "ASSUMED damping module (eddy-current brake) viscous coefficient",
            "unit": "Nm s/rad",
            "ge": 0,
            "le": 1e4,
        },
    )
    inertia_load: bool = field(default=False, metadata={"doc": "inertia load module attached"})
    load_inertia_kg_m2: float = field(
        default=1.2e-4,
        metadata={
            "doc": "ASSUMED inertia of the inertia load module",
            "unit": "kg m^2",
            "ge": 0,
            "le": 100,
        },
    )
    backlash: bool = field(
        default=False, metadata={"doc": "backlash module between motor and load"}
    )
    backlash_deg: float = field(
        default=2.0,
        metadata={
            "doc": "ASSUMED dead-zone half width delta of the backlash module",
            "unit": "deg",
            "ge": 0,
            "le": 180,
        },
    )
    coupling_stiffness_nm_rad: float = field(
        default=5.0,
        metadata={
            "doc": "ASSUMED stiffness of the coupling once the backlash is closed",
            "unit": "Nm/rad",
            "gt": 0,
            "le": 1e8,
        },
    )
    coupling_damping_nm_s_rad: float = field(
        default=0.0,
        metadata={
            "doc": "ASSUMED coupling damping while in contact",
            "unit": "Nm s/rad",
            "ge": 0,
            "le": 1e4,
        },
    )
    coupling_inertia_kg_m2: float = field(
        default=2.0e-5,
        metadata={
            "doc": "ASSUMED load-side disc of the backlash module (with backlash only)",
            "unit": "kg m^2",
            "gt": 0,
            "le": 100,
        },
    )
    coulomb_nm: float = field(
        default=0.0,
        metadata={"doc": "Coulomb friction at the motor", "unit": "Nm", "ge": 0, "le": 1e4},
    )
    load_torque_nm: float = field(
        default=0.0,
        metadata={
            "doc": "constant load torque disturbance on the load side",
            "unit": "Nm",
            "ge": -1e4,
            "le": 1e4,
        },
    )


RigModel = ThreeInertiaParams | DcMotorParams | ModularServoParams


@dataclass(frozen=True)
class DriveParams:
    """The drive between command and plant: saturation it always applies, optional lag."""

    limit: float = field(
        default=3.84,
        metadata={"doc": "drive saturation |u| (Nm, or the rig's input unit)", "gt": 0, "le": 1e4},
    )
    lag_s: float = field(
        default=0.0,
        metadata={
            "doc": "first-order current/torque loop lag, 0 = none",
            "unit": "s",
            "ge": 0,
            "le": 10,
        },
    )


@dataclass(frozen=True)
class RigConfig:
    """The rig as the emulator plays it (also what `hil model info` describes)."""

    profile: Literal["hilrig", "cia402"] = field(
        default="hilrig",
        metadata={
            "doc": "rig profile: hilrig (this project's DBC, torque or voltage) or cia402 (a CANopen CiA 402 drive, cyclic synchronous torque; the `cia402:` section)"
        },
    )
    model: RigModel = field(
        default_factory=ThreeInertiaParams, metadata={"doc": "plant model, by `type`"}
    )
    drive: DriveParams = field(default_factory=DriveParams)
    watchdog_s: float = field(
        default=0.05,
        metadata={
            "doc": "no valid COMMAND for this long: input to zero, latched fault",
            "unit": "s",
            "gt": 0,
            "le": 60,
        },
    )
    sync_timeout_s: float = field(
        default=0.05,
        metadata={
            "doc": "no SYNC for this long: input to zero, latched fault",
            "unit": "s",
            "gt": 0,
            "le": 60,
        },
    )
    heartbeat_period_s: float = field(
        default=0.1, metadata={"doc": "HEARTBEAT period", "unit": "s", "ge": 0.001, "le": 60}
    )
    max_sync_catch_up_s: float = field(
        default=0.1,
        metadata={
            "doc": "lockstep: most plant time one SYNC advances; a longer seq jump re-anchors (counted: sync_catch_up_clamped); at least one period",
            "unit": "s",
            "gt": 0,
            "le": 1.0,
        },
    )
