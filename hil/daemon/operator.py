"""The operator's desk: ``hil ctl`` requests, from the control socket's thread to the loop's.

The socket is served off the loop thread (:class:`hil.daemon.ctl.CtlServer`). What changes
the run (arm, stop, a setpoint, new gains) is queued here and applied by the loop at a cycle
boundary (:meth:`OperatorDesk.apply`), one request after another; the socket thread waits
for the reply. What takes long (building a new controller: 0.3-1 s for a fractional law)
is done on the socket thread first, so the loop only swaps it in (bumplessly). ``status`` is
read on the socket thread from what the loop publishes, without stopping it.
"""

from __future__ import annotations

import collections
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from hil.daemon.cycle import Refused
from hil.schema import ConfigError

if TYPE_CHECKING:
    from hil.daemon.loop import ControlLoop

#: how long a request may wait for the loop's next cycle boundary (lockstep or realtime)
REPLY_TIMEOUT_S = 5.0

#: a queued act: ``(loop, n) -> reply``
Act = Callable[["ControlLoop", int], dict]


@dataclass
class _Pending:
    act: Act
    done: threading.Event = field(default_factory=threading.Event)
    reply: dict | None = None


class OperatorDesk:
    """Requests waiting for the loop, and what the loop must log for the socket thread."""

    def __init__(self) -> None:
        self._queue: collections.deque[_Pending] = collections.deque()
        self._notes: collections.deque[tuple[str, str]] = collections.deque(maxlen=1000)
        self.shutdown = False  #: ``hil ctl shutdown``: the loop stops and ends
        self.config_revision = 0

    @property
    def pending(self) -> bool:
        return bool(self._queue) or bool(self._notes)

    def note(self, level: str, message: str) -> None:
        """An event from the socket thread; the loop logs it at its next cycle boundary.
        An accepted ``status`` (a query, polled by ``watch``) is not an event."""
        if message.startswith("ctl status ") and message.endswith(": accepted"):
            return
        self._notes.append((level, message))

    def submit(self, act: Act, timeout_s: float = REPLY_TIMEOUT_S) -> dict:
        """Queue ``act`` for the loop and wait for its reply (socket thread)."""
        item = _Pending(act)
        self._queue.append(item)
        if not item.done.wait(timeout_s):
            return {
                "ok": False,
                "error": f"the loop did not take the request within {timeout_s:g} s",
            }
        return item.reply or {"ok": False, "error": "no reply"}

    def apply(self, loop: ControlLoop, n: int) -> None:
        """Run the queued acts on the loop's thread, before cycle ``n``'s update."""
        while self._notes:
            loop.event(*self._notes.popleft())
        while self._queue:
            item = self._queue.popleft()
            try:
                item.reply = item.act(loop, n)
            except (Refused, ConfigError) as exc:
                item.reply = {"ok": False, "error": str(exc)}
            except Exception as exc:  # a bug must not end the loop
                item.reply = {"ok": False, "error": f"internal: {type(exc).__name__}: {exc}"}
            item.done.set()


def make_handler(loop: ControlLoop, desk: OperatorDesk) -> Callable[[Any], dict]:
    """The control socket's handler for ``loop`` (runs on the socket thread)."""

    def handle(req) -> dict:
        who = f"uid {req.uid} pid {req.pid}"
        cmd = req.command
        if cmd == "status":
            return {"ok": True, **status_of(loop)}
        if cmd == "shutdown":
            desk.shutdown = True
            return {"ok": True, "message": "shutting down: stop, then exit"}
        if cmd in ("arm", "disarm", "stop", "estop", "reset"):
            return desk.submit(_supervisor_act(cmd, who))
        if cmd == "setpoint":
            return desk.submit(_setpoint_act(loop, [(0.0, float(req.args["value"]))], who))
        if cmd == "profile":
            return desk.submit(_profile_act(loop, req.args["setpoint"], who))
        if cmd in ("set", "reload"):
            return _change(loop, desk, req, who)
        return {"ok": False, "error": f"unknown command {cmd!r}"}

    return handle


def _supervisor_act(cmd: str, who: str) -> Act:
    def act(loop: ControlLoop, n: int) -> dict:
        message = getattr(loop.supervisor, cmd)(who)
        loop.log_events(loop.supervisor.take_events())
        return {"ok": True, "message": message, "state": str(loop.supervisor.state), "seq": n}

    return act


def _check_speed(loop: ControlLoop, steps) -> None:
    vmax = loop.cfg.limits.speed_max_rad_s
    for i, (_, v) in enumerate(steps):
        if vmax is not None and abs(v) > vmax:
            raise ConfigError(
                f"setpoint.steps[{i}]", v, f"is beyond limits.speed_max_rad_s = {vmax:g}"
            )


def _setpoint_act(loop: ControlLoop, steps, who: str) -> Act:
    _check_speed(loop, steps)

    def act(loop: ControlLoop, n: int) -> dict:
        loop.set_profile(steps, n)
        loop.event(
            "info", f"setpoint profile {steps[:3]}{'...' if len(steps) > 3 else ''} by {who}"
        )
        return {"ok": True, "message": "setpoint applied", "seq": n}

    return act


def _profile_act(loop: ControlLoop, mapping: Any, who: str) -> Act:
    from hil.config import SetpointConfig
    from hil.schema import from_mapping

    sp = from_mapping(SetpointConfig, mapping, "setpoint")
    return _setpoint_act(loop, [tuple(s) for s in sp.steps], who)


def _change(loop: ControlLoop, desk: OperatorDesk, req, who: str) -> dict:
    """``set`` / ``reload``: validate and build off the loop thread, swap at a boundary."""
    from hil.daemon.changes import apply_reload, apply_set
    from hil.daemon.controller_builder import build_law, build_limits

    try:
        if req.command == "set":
            new, changed = apply_set(loop.cfg, dict(req.args["values"]))
        else:
            new, changed = apply_reload(loop.cfg, req.args["config"], req.args.get("source", ""))
        if not changed:
            return {"ok": True, "message": "nothing changed", "changed": []}
        if new.limits.speed_max_rad_s is not None:
            _check_speed(loop, loop.setpoint.steps)
        law = build_law(new.controller, new.timing.period_s)
        limits = build_limits(new.limits)
    except ConfigError as exc:
        return {"ok": False, "error": str(exc)}

    def act(loop: ControlLoop, n: int) -> dict:
        rev = loop.apply_config(
            new, law, limits, changed, n, source=f"hil ctl {req.command} by {who}"
        )
        return {"ok": True, "message": f"config revision {rev}", "changed": changed, "seq": n}

    return desk.submit(act)


def _since_start(loop: ControlLoop) -> dict:
    lat, cyc = loop.jitter.since_start()
    n = loop.result.cycles
    keys = ("median", "p99", "max")
    return {
        "lateness_us": {**_none_nan(dict(zip(keys, lat, strict=True))), "n": n},
        "wake_to_command_us": {**_none_nan(dict(zip(keys, cyc, strict=True))), "n": n},
    }


def _none_nan(d: dict) -> dict:
    return {k: (None if v != v else v) for k, v in d.items()}


def status_of(loop: ControlLoop) -> dict:
    """The daemon's status (read on the socket thread: copies, never locks the loop)."""
    from hil.daemon.timing import percentiles_us

    sup, res = loop.supervisor, loop.result
    lat, cyc = loop.jitter.lateness_us, loop.jitter.cycle_us
    last = max(1, round(10.0 / loop.period_s))
    sink = loop.sink
    return {
        "state": str(sup.state),
        "cause": sup.fault_reason,
        "armed": str(sup.state) in ("armed", "running", "stopping"),
        "dry_run": loop.dry_run,
        "setpoint_rad_s": sup.last_step.setpoint_rad_s,
        "speed_rad_s": sup.last_step.speed_rad_s,
        "command": sup.last_step.command.value,
        "cycles": res.cycles,
        "config_revision": loop.config_revision,
        "stats": {
            "since_start": _since_start(loop),
            "last_10s": {
                "lateness_us": percentiles_us(lat[-last:]),
                "wake_to_command_us": percentiles_us(cyc[-last:]),
            },
            "overruns": loop.jitter.overruns,
            "skipped_cycles": loop.jitter.skipped,
            "encoder_missing": sup.counters.encoder_missing,
            "stale_encoder": loop.rig.stale,
            "foreign_sync": loop.rig.foreign_sync,
            "malformed": sum(loop.rig.malformed().values()),
            "bus_load": loop.load.load_worst,
            "bus": dict(getattr(loop.bus, "stats", {}) or {}),
        },
        "log": {
            "path": str(getattr(sink, "path", "") or ""),
            "dropped": int(sink.dropped),
            "writer_alive": bool(sink.writer_alive()),
        },
        "pid": os.getpid(),
    }
