"""The live view: the log's records served over the Foxglove WebSocket protocol.

``hil run --live`` and ``hil sim --wall-clock --live`` ask the writer process
(:mod:`hil.mcapio.writer_proc`) to run foxglove-sdk's WebSocket server beside the file: the
loop already hands every record to that process, so the loop pays nothing more. After each
frame of records is written to the file, :class:`LiveServer` publishes a decimated copy,
the very JSON bytes the file got, on channels with the file's topics and JSON Schemas.

What is served (the rule, :class:`Decimator`): /hil/cycle and /plant/state every ``step``-th
seq (``step = round(1 / (rate_hz * period_s))``, seqs that are multiples of ``step``, so both
topics show the same cycles); every /hil/events, /hil/config and /hil/stats record; no CAN
frames (thousands a second: they are in the file).

Publishing never blocks the writer: the server keeps a bounded backlog per client and drops
a slow client's oldest messages (foxglove-sdk's ``message_backlog_size``), and an error from
a publish is counted, never raised. foxglove-sdk is imported only in the writer process,
only with ``--live``; the command line checks that it is installed (:func:`live_options`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import ipaddress
import json
import socket
from collections.abc import Callable
from typing import Any

from hil.mcapio.topics import CONFIG, CYCLE, EVENTS, PLANT_STATE, STATS
from hil.schema import ConfigError

#: what to run when foxglove-sdk is missing
INSTALL_HINT = "pip install 'hil-fo[live]'"
#: served one record in every ``step`` (by seq)
DECIMATED = frozenset({CYCLE, PLANT_STATE})
#: served whole
PASSED = frozenset({CONFIG, EVENTS, STATS})
SERVED = DECIMATED | PASSED
#: messages foxglove-sdk queues per client before it drops that client's oldest
BACKLOG_MESSAGES = 1024
SERVER_NAME = "hil-fo"

_SEQ_PREFIX = b'{"seq":'


def decimation_step(rate_hz: float, period_s: float) -> int:
    """Cycles per served /hil/cycle record: ``rate_hz`` at one cycle per ``period_s``
    (1 when the rate is the loop's or above)."""
    return max(1, round(1.0 / (rate_hz * period_s)))


def seq_of(data: bytes) -> int | None:
    """The ``seq`` of an encoded record, None when it has none.

    Cycle and plant-state records are built with ``seq`` first, so the fast path reads the
    digits after ``{"seq":`` without parsing the rest; any other layout is parsed whole."""
    if data.startswith(_SEQ_PREFIX):
        digits = data[7 : data.find(b",", 7)]  # to the comma, or the closing brace
        if digits.isdigit():
            return int(digits)
    try:
        seq = json.loads(data).get("seq")
    except (ValueError, AttributeError):
        return None
    return seq if type(seq) is int else None


class Decimator:
    """Which records the live view serves (the rule in the module docstring)."""

    def __init__(self, step: int) -> None:
        if step < 1:
            raise ValueError(f"decimation step must be >= 1, not {step}")
        self.step = step

    def keep(self, topic: str, data: bytes) -> bool:
        if topic in PASSED:
            return True
        if topic not in DECIMATED:
            return False
        seq = seq_of(data)
        return seq is not None and seq % self.step == 0


def schema_message(topic: str) -> tuple[str, bytes]:
    """The schema name and bytes the MCAP file registers for ``topic`` (same JSON, compact)."""
    from hil.mcapio import schemas

    schema = schemas.schema_for(topic)
    return schema.get("title", topic), json.dumps(schema, separators=(",", ":")).encode()


class LiveServer:
    """foxglove-sdk's WebSocket server on ``host:port`` with one channel per served topic.

    Built in the writer process only (it imports foxglove). :meth:`publish` is best-effort:
    it takes a frame of ``(topic, log_time_ns, record)`` items after the file got them."""

    def __init__(self, host: str, port: int, step: int, *, name: str = SERVER_NAME) -> None:
        import foxglove

        from hil.mcapio import schemas

        self._encode = schemas.encode
        self.decimator = Decimator(step)
        self.published = 0
        self.errors = 0
        self._context = foxglove.Context()
        # Every channel exists before the server listens: a client that connected while they
        # were being added was advertised a channel its session did not know, and its
        # subscribe was refused ("Unknown channel ID": 3 of 22 runs of test_live_view, 0 of 25 since).
        self._logs: dict[str, Callable[..., None]] = {}
        for topic in sorted(SERVED):
            title, data = schema_message(topic)
            channel = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=title, encoding=schemas.SCHEMA_ENCODING, data=data),
                message_encoding=schemas.MESSAGE_ENCODING,
                context=self._context,
            )
            self._logs[topic] = channel.base.log  # bytes, log_time, sink_id: no Python wrapper
        self._server = foxglove.start_server(
            name=name,
            host=host,
            port=port,
            context=self._context,
            message_backlog_size=BACKLOG_MESSAGES,
        )
        self.port = self._server.port

    def publish(self, items: list) -> None:
        """Serve the kept records of one frame; never raises."""
        keep, logs, encode = self.decimator.keep, self._logs, self._encode
        for topic, log_time_ns, record in items:
            try:
                log = logs.get(topic)
                if log is None:
                    continue
                data = record if type(record) is bytes else encode(record)
                if keep(topic, data):
                    log(data, log_time_ns, None)
                    self.published += 1
            except Exception:  # a live view must never cost the log a record
                self.errors += 1

    def tee(self, write: Callable[[list], None]) -> Callable[[list], None]:
        """``write`` (the file), then :meth:`publish`: the ring's frame handler."""
        publish = self.publish

        def handle(items: list) -> None:
            write(items)
            publish(items)

        return handle

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self._server.stop()


def start_from_args(live: dict) -> LiveServer:
    """The server the sink asked for (:func:`writer_args`); ConfigError when it cannot listen."""
    try:
        return LiveServer(live["host"], live["port"], live["step"])
    except ImportError as exc:
        raise ConfigError("--live", True, f"needs foxglove-sdk ({exc}): {INSTALL_HINT}") from None
    except Exception as exc:  # foxglove raises its own error types for a busy port
        raise ConfigError(
            "logging.live.port", live["port"], f"cannot listen on {live['host']}: {exc}"
        ) from None


# --- the command line ----------------------------------------------------------------


def add_live_arguments(parser: argparse.ArgumentParser, *, sim: bool = False) -> None:
    """``--live`` and ``--live-port`` (hil run, hil sim)."""
    needs = " (with --wall-clock only)" if sim else ""
    parser.add_argument(
        "--live",
        action="store_true",
        help=f"serve the log's records live over the Foxglove WebSocket protocol{needs} on "
        "logging.live.host:port (default ws://127.0.0.1:8765; a host other than loopback must "
        "be set in the config, never by a flag), /hil/cycle and /plant/state decimated to "
        "logging.live.rate_hz; needs the live extra (" + INSTALL_HINT + "); docs/live.md",
    )
    parser.add_argument(
        "--live-port",
        type=int,
        metavar="PORT",
        help="the live view's TCP port (default: logging.live.port)",
    )


def live_options(args: argparse.Namespace, cfg: Any) -> dict | None:
    """What ``--live`` asks the writer process for (:func:`writer_args`), or None without it.

    ConfigError (exit 2) before anything is opened: ``--live-port`` without ``--live`` or out
    of bounds, no log to serve from, foxglove-sdk missing, or the port already taken."""
    from hil.config import LiveConfig
    from hil.schema import from_mapping, to_plain

    port = getattr(args, "live_port", None)
    if not args.live:
        if port is not None:
            raise ConfigError("--live-port", port, "needs --live")
        return None
    if args.no_log or not cfg.logging.enabled:
        raise ConfigError(
            "--live",
            True,
            "serves the log writer's records: it needs a log (drop --no-log, "
            "set logging.enabled: true)",
        )
    live = cfg.logging.live
    if port is not None:
        try:
            live = from_mapping(LiveConfig, {**to_plain(live), "port": port})
        except ConfigError as exc:
            raise ConfigError("--live-port", port, exc.allowed) from None
    if importlib.util.find_spec("foxglove") is None:
        raise ConfigError(
            "--live", True, f"needs foxglove-sdk, which is not installed: {INSTALL_HINT}"
        )
    check_port_free(
        live.host, live.port, "--live-port" if port is not None else "logging.live.port"
    )
    return writer_args(live, cfg.timing.period_s)


def writer_args(live: Any, period_s: float) -> dict:
    """The live view's part of the writer process's arguments (JSON)."""
    return {
        "host": live.host,
        "port": live.port,
        "rate_hz": live.rate_hz,
        "step": decimation_step(live.rate_hz, period_s),
        "loopback": is_loopback(live.host),
    }


def is_loopback(host: str) -> bool:
    return host == "localhost" or ipaddress.ip_address(host).is_loopback


def check_port_free(host: str, port: int, key: str) -> None:
    """ConfigError naming ``key`` when ``host:port`` cannot be listened on now."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError(
                key, port, f"cannot listen on {host}:{port} ({exc.strerror}); choose another port"
            ) from None


def url(live: dict) -> str:
    """The address a client opens."""
    host = live["host"]
    return f"ws://[{host}]:{live['port']}" if ":" in host else f"ws://{host}:{live['port']}"


def announcement(live: dict) -> str:
    """One line for the operator (and the log's events): where, what, and a warning off loopback."""
    line = (
        f"live view on {url(live)} (Foxglove: Open connection -> Foxglove WebSocket); "
        f"/hil/cycle and /plant/state every {live['step']} cycles (~{live['rate_hz']:g} Hz)"
    )
    if not live["loopback"]:
        line += "; NOT loopback: anyone who can reach this host can watch the run"
    return line
