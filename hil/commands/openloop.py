"""Open-loop experiments through the daemon's loop, shared by `hil identify` and `hil commission`.

A run is the normal loop (:class:`hil.daemon.loop.ControlLoop`) with the config's controller
replaced by :class:`hil.ident.openloop.FeedthroughLaw` and the setpoint profile by the
command table, so the log, limits, trips and rig layer are those of `hil sim` / `hil run`.
The following-error trip is off (a command is not a speed); the speed trip stays.
``--sim`` runs lockstep against the embedded emulator (as `hil sim`); otherwise the real bus
of the config (as `hil run`), which needs the operator's --arm.

``rig_cfg`` (tests, commissioning drills) is the config the emulator plays, when it differs
from the one the daemon believes (a reversed encoder, a wrong counts/rev).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hil.schema import ConfigError

#: the /hil/cycle fields an experiment keeps in memory for its fits and checks
KEPT = ("seq", "command_applied", "command_mode", "speed_rad_s", "count_unwrapped", "state")


class TeeSink:
    """Passes everything to ``sink`` and keeps :data:`KEPT` of each /hil/cycle record."""

    def __init__(self, sink):
        from hil.mcapio.topics import CYCLE

        self._sink = sink
        self._cycle = CYCLE
        self.rows: dict[str, list] = {k: [] for k in KEPT}
        self.logs_frames = getattr(sink, "logs_frames", True)
        self.logs_records = True  # it keeps some, even of a sink that discards them

    def __getattr__(self, name):
        return getattr(self._sink, name)

    def _keep(self, topic, rec) -> None:
        if topic == self._cycle:
            for k in KEPT:
                self.rows[k].append(rec[k])

    def put(self, topic, record, log_time_ns=None) -> bool:
        self._keep(topic, record)
        return self._sink.put(topic, record, log_time_ns)

    def put_wait(self, topic, record, log_time_ns=None, timeout_s=None) -> bool:
        self._keep(topic, record)
        return self._sink.put_wait(topic, record, log_time_ns, timeout_s)

    def put_many(self, items) -> bool:
        for topic, rec, _t in items:
            self._keep(topic, rec)
        return self._sink.put_many(items)

    def put_many_wait(self, items, timeout_s=None) -> bool:
        for topic, rec, _t in items:
            self._keep(topic, rec)
        return self._sink.put_many_wait(items, timeout_s)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.rows.items()}


@dataclass
class ExperimentRun:
    """A finished open-loop run: the loop's result, the kept cycle fields, the rig's side."""

    result: object
    cycles: dict[str, np.ndarray]
    plant_states: list[dict] = field(default_factory=list)
    emulator_counters: dict = field(default_factory=dict)


def open_loop_config(cfg):
    """``cfg`` for an open-loop run: no following-error trip (the setpoint is a command)."""
    return dataclasses.replace(
        cfg, limits=dataclasses.replace(cfg.limits, following_error_rad_s=None)
    )


def customise(loop, table: np.ndarray):
    """Put the feedthrough law and the table into a constructed loop; the profile."""
    from hil.control.base import Controller
    from hil.daemon.controller_builder import build_limits
    from hil.ident.openloop import FeedthroughLaw, TableProfile

    cfg = loop.cfg
    loop.supervisor.controller = Controller(
        FeedthroughLaw(), build_limits(cfg.limits), cfg.timing.period_s
    )
    profile = TableProfile(table, cfg.timing.period_s)
    loop.setpoint = profile
    return profile


#: cycles allowed before running begins (init -> ready -> armed -> running, a reset edge)
LEAD_CYCLES = 50


def run_sim_table(
    cfg,
    table: np.ndarray,
    sink=None,
    *,
    rig_cfg=None,
    seed: int = 0,
    should_stop: Callable[[], int] | None = None,
    on_progress=None,
    hook: Callable[[object], None] | None = None,
) -> ExperimentRun:
    """Play ``table`` open loop against the embedded emulator, lockstep (as `hil sim`).
    ``hook(loop)`` may wrap more around the loop (commissioning's watchdog drill)."""
    from hil.daemon.inprocess_rig import InProcessRig, check_sim_config
    from hil.daemon.loop import ControlLoop
    from hil.daemon.timing import SimulatedClock
    from hil.mcapio.sink import NullSink
    from hil.mcapio.topics import PLANT_STATE

    cfg = open_loop_config(cfg)
    rig_cfg = rig_cfg or cfg
    settings = check_sim_config(rig_cfg)
    tee = TeeSink(sink or NullSink())
    states: list[dict] = []

    def on_state(rec: dict) -> None:
        states.append(rec)
        tee.put_wait(PLANT_STATE, rec, round(rec["plant_time_s"] * 1e9), 1.0)

    clock = SimulatedClock()
    rig = InProcessRig(rig_cfg, clock, settings=settings, on_state=on_state, seed=seed)
    try:
        profile = None
        loop = ControlLoop(
            cfg,
            rig,
            clock,
            sink=tee,
            duration_s=(len(table) + LEAD_CYCLES) * cfg.timing.period_s,
            should_stop=lambda: (should_stop() if should_stop else 0) or int(profile.done),
            on_progress=on_progress,
            answers_synchronously=True,
            armed=True,
            ramp_at_end=False,
        )
        profile = customise(loop, table)
        if hook is not None:
            hook(loop)
        result = loop.run()
        _ended_by_table(result, profile)
    finally:
        rig.shutdown()
    return ExperimentRun(result, tee.arrays(), states, rig.emulator.counters())


def _ended_by_table(result, profile) -> None:
    """The table's end stops the loop through should_stop, which the loop reports as a
    signal: say what it was (a real signal before the end keeps "signal")."""
    if profile is not None and profile.done and result.reason == "signal":
        result.reason = "end of the excitation"


def run_bus_table(
    args, cfg, table: np.ndarray, sink, *, on_progress=None, hook=None
) -> ExperimentRun:
    """Play ``table`` open loop on the config's real bus (as `hil run`: realtime, or
    ``args.lockstep`` against `hil emulate --lockstep`; armed by the operator's --arm, one
    daemon per rig); the caller opened ``sink``."""
    from drivers.bus import BusOpenError, RigBus, bitrate_in_effect, open_bus_from
    from drivers.protocol import DAEMON_LISTEN, Protocol
    from hil.commands.common import Stopper
    from hil.daemon.busload import checked_bus_load, checked_requested_bitrate
    from hil.daemon.loop import ControlLoop
    from hil.daemon.rig_lock import RigLock, rig_lock_key_of_bus
    from hil.daemon.timing import MonotonicClock, SimulatedClock, apply_realtime_logged

    if not getattr(args, "arm", False):
        raise ConfigError("--arm", False, "an excitation on a real rig needs the operator's --arm")
    cfg = open_loop_config(cfg)
    requested = checked_requested_bitrate(cfg.bus, args)
    proto = Protocol(cfg.bus.node_id, cfg.bus.id_base)
    checked_bus_load(cfg, proto, requested.bitrate)
    try:
        raw_bus = open_bus_from(cfg.bus, args)
    except BusOpenError as exc:
        raise ConfigError("bus", cfg.bus.channel, str(exc)) from None
    bitrate = bitrate_in_effect(raw_bus, requested)
    lock = RigLock(rig_lock_key_of_bus(raw_bus, cfg.bus.node_id, cfg.bus.id_base)).acquire()
    tee = TeeSink(sink)
    try:
        bus = RigBus(raw_bus, can_filters=proto.filters(DAEMON_LISTEN))
        lockstep = bool(getattr(args, "lockstep", False))
        clock = (
            SimulatedClock()
            if lockstep
            else MonotonicClock(round(cfg.timing.realtime.spin_us * 1e3))
        )
        with Stopper() as stop:
            profile = None
            loop = ControlLoop(
                cfg,
                bus,
                clock,
                sink=tee,
                duration_s=(len(table) + LEAD_CYCLES) * cfg.timing.period_s,
                should_stop=lambda: stop() or int(profile.done),
                on_progress=on_progress,
                protocol=proto,
                bitrate=bitrate,
                armed=True,
            )
            profile = customise(loop, table)
            if hook is not None:
                hook(loop)
            if not lockstep:
                apply_realtime_logged(cfg.timing.realtime, loop.event)
            result = loop.run()
            _ended_by_table(result, profile)
    finally:
        raw_bus.shutdown()
        lock.release()
    return ExperimentRun(result, tee.arrays())


def running_slice(cycles: dict[str, np.ndarray]) -> slice:
    """The cycles from the first in state running (the table's first value) on."""
    states = cycles["state"]
    idx = np.flatnonzero(states == "running")
    if idx.size == 0:
        raise RuntimeError("the run never reached running: nothing was excited")
    return slice(int(idx[0]), None)
