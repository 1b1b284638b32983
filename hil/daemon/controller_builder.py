"""Where config meets control: the controller an experiment config describes.

    ctrl = build_controller(cfg)          # cfg: hil.config.ExperimentConfig
    out = ctrl.step(setpoint, measurement, drive_saturated=status_bit)   # once per cycle
    switch_controller(ctrl, new_controller_cfg)                          # bumpless

``out`` is a :class:`~hil.control.base.ControlOutput` (u, u_unlimited, saturated,
integral, fault); the same object is reused every step. ``hil/control`` stays free of
config, I/O and clocks; this module only translates.
"""

from __future__ import annotations

from hil.config import (
    ControllerConfig,
    ExperimentConfig,
    FopiConfig,
    LimitsConfig,
    PiConfig,
    PidConfig,
    PidkConfig,
)
from hil.control.base import Controller, ControlOutput
from hil.control.fopi import make_fopi
from hil.control.integer import make_pi, make_pid
from hil.control.limits import Limits
from hil.control.pidk import make_pidk

__all__ = [
    "ControlOutput",
    "Controller",
    "build_controller",
    "build_law",
    "build_limits",
    "switch_controller",
]


def build_law(c: ControllerConfig, period: float):
    """The control law of a ``controller:`` section at period T."""
    if isinstance(c, PidkConfig):
        return make_pidk(
            c.kp, c.ki, c.kd, c.k, period, memory=c.memory_length, realisation=c.realisation
        )
    if isinstance(c, FopiConfig):
        return make_fopi(
            c.kp,
            c.ki,
            c.alpha,
            period,
            realisation=c.realisation,
            split=c.split,
            approx_order=c.approx_order,
            band=tuple(c.band_rad_s),
            discretisation=c.discretisation,
            prewarp=c.prewarp_rad_s,
            memory=c.memory_length,
        )
    if isinstance(c, PiConfig):
        return make_pi(c.kp, c.ki, period)
    if isinstance(c, PidConfig):
        return make_pid(c.kp, c.ki, c.kd, period, setpoint_weighting=c.setpoint_weighting)
    raise TypeError(f"unknown controller config {type(c).__name__}")


def build_limits(lim: LimitsConfig) -> Limits:
    return Limits(
        upper=lim.output_max,
        lower=lim.lower,
        rate_per_s=lim.rate_limit_per_s,
        anti_windup=lim.anti_windup.method,
        tracking_gain=lim.anti_windup.tracking_gain,
    )


def build_controller(cfg: ExperimentConfig) -> Controller:
    """The controller of an experiment: ``cfg.controller``, ``cfg.limits``, ``cfg.timing.period_s``."""
    period = cfg.timing.period_s
    return Controller(build_law(cfg.controller, period), build_limits(cfg.limits), period)


def switch_controller(
    ctrl: Controller, controller: ControllerConfig, limits: LimitsConfig | None = None
) -> None:
    """Bumpless change to a new ``controller:`` section (and optionally new limits)."""
    law = build_law(controller, ctrl.period)
    ctrl.switch(law, None if limits is None else build_limits(limits))
