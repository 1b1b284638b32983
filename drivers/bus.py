"""Opening a CAN bus the python-can way, and a receive/send wrapper that counts what goes wrong.

:func:`open_bus_from` takes the config's bus section and the CLI's ``-i/-c/-b/--bus-kwargs``
(:func:`add_bus_arguments`; CLI wins); whatever is left unset comes from python-can's own
sources (config file section ``context``, ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``).
Every way opening fails is one :class:`BusOpenError`. :class:`RigBus` wraps the
bus: kernel receive filters for our ids, a large socket receive buffer and the kernel's
receive-drop counter (SO_RXQ_OVFL) on SocketCAN, ENOBUFS on send counted, error frames
decoded into counted events, and a lost bus raised as :class:`BusLost`.

Timestamps: on SocketCAN a received frame's ``timestamp`` is the kernel's receive time
(SO_TIMESTAMPNS, CLOCK_REALTIME, seconds); on python-can's ``virtual`` bus it is
``time.time()`` at the sender's ``send``.
"""

from __future__ import annotations

import argparse
import errno
import select
import socket
import struct
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import can

# linux/socket.h (x86, arm, most others): not exported by Python's socket module
SO_RCVBUFFORCE = 33
SO_TIMESTAMPNS = 35
SO_RXQ_OVFL = 40
CAN_RAW_FILTER_ALL_ERRORS = 0x1FFFFFFF
CANFD_MTU = 72

# linux/can/error.h: error classes in the id of an error frame
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
# data[1] of a CAN_ERR_CRTL error frame
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

_CLASS_EVENTS = (
    (CAN_ERR_TX_TIMEOUT, "tx_timeout"),
    (CAN_ERR_LOSTARB, "lost_arbitration"),
    (CAN_ERR_PROT, "protocol_error"),
    (CAN_ERR_TRX, "transceiver_error"),
    (CAN_ERR_ACK, "no_ack"),
    (CAN_ERR_BUSOFF, "bus_off"),
    (CAN_ERR_BUSERROR, "bus_error"),
    (CAN_ERR_RESTARTED, "restarted"),
)
_CRTL_EVENTS = (
    (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW, "controller_overflow"),
    (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING, "error_warning"),
    (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE, "error_passive"),
    (CAN_ERR_CRTL_ACTIVE, "error_active"),
)
#: errno values that mean the interface is gone or down
_LOST_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF})


class BusOpenError(RuntimeError):
    """The bus could not be opened (bad interface, missing channel, no driver)."""


class BusLost(RuntimeError):
    """The bus is unusable: interface down or gone, or the controller went bus-off.

    ``reason`` is ``"bus_off"``, ``"interface_down"`` or ``"error"``. A bus-off controller
    may come back (a ``restarted`` event follows); an interface that went down needs the
    caller to stop or reopen.
    """

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        self.detail = detail
        super().__init__(f"CAN bus lost ({reason}): {detail}")


@dataclass(frozen=True)
class BusEvent:
    """One decoded error-frame event (or a drop/ENOBUFS burst), with its frame time."""

    kind: str
    timestamp: float
    detail: str = ""


def decode_error_frame(msg: can.Message) -> list[str]:
    """Event kinds carried by one SocketCAN error frame (linux/can/error.h)."""
    cls = msg.arbitration_id
    kinds = [kind for bit, kind in _CLASS_EVENTS if cls & bit]
    if cls & CAN_ERR_CRTL and len(msg.data) > 1:
        kinds += [kind for bits, kind in _CRTL_EVENTS if msg.data[1] & bits]
    return kinds or ["unspecified_error"]


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The python-can bus options (-i/-c/-b/--bus-kwargs), exactly as can.logger has them."""
    import can.cli

    can.cli.add_bus_arguments(
        parser, group_title="bus (python-can; overrides the config's bus section)"
    )


def bus_kwargs_from(
    *,
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    context: str | None = None,
    namespace: argparse.Namespace | None = None,
) -> dict[str, Any]:
    """The kwargs for ``can.Bus``: config values, overridden by the CLI namespace (can.cli)."""
    kwargs: dict[str, Any] = {}
    for key, value in (("interface", interface), ("channel", channel), ("bitrate", bitrate)):
        if value is not None:
            kwargs[key] = value
    if context is not None:
        kwargs["config_context"] = context
    if namespace is not None:
        for key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing"):
            value = getattr(namespace, key, None)
            if value is not None:
                kwargs[key] = value
        kwargs.update(getattr(namespace, "bus_kwargs", None) or {})
    return kwargs


def open_bus(**kwargs: Any) -> can.BusABC:
    """``can.Bus(**kwargs)`` with one clear error type for every way it can fail."""
    try:
        return can.Bus(**kwargs)
    except Exception as exc:  # python-can raises many types (OSError, CanError, ValueError...)
        shown = ", ".join(f"{k}={v!r}" for k, v in kwargs.items()) or "python-can defaults"
        raise BusOpenError(f"cannot open CAN bus ({shown}): {type(exc).__name__}: {exc}") from exc


def open_bus_from(bus_cfg: Any, namespace: argparse.Namespace | None = None) -> can.BusABC:
    """The bus of a config's bus section (``interface``, ``channel``, ``bitrate``, ``context``;
    duck-typed), overridden by the CLI's bus options in ``namespace``. Raises
    :class:`BusOpenError` (the commands exit with status 2 on it).
    """
    return open_bus(
        **bus_kwargs_from(
            interface=bus_cfg.interface,
            channel=bus_cfg.channel,
            bitrate=bus_cfg.bitrate,
            context=bus_cfg.context,
            namespace=namespace,
        )
    )


#: frames a single recv skips (foreign, error) before it returns None to its caller
MAX_SKIPPED_PER_RECV = 10_000


def _is_socketcan(bus: can.BusABC) -> bool:
    sock = getattr(bus, "socket", None)
    return isinstance(sock, socket.socket) and sock.family == getattr(socket, "AF_CAN", 29)


class RigBus:
    """A python-can bus with our filters, counters and error handling.

    ``stats`` counts ``rx``, ``tx``, ``rx_kernel_drops`` (SO_RXQ_OVFL, SocketCAN only),
    ``tx_enobufs``, ``tx_buffer_full``, ``tx_errors``, ``error_frames`` and each error event kind; ``events``
    keeps the last ``max_events`` :class:`BusEvent`. ``recv`` returns data frames only.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        can_filters: list[dict] | None = None,
        receive_buffer_bytes: int | None = None,
        max_events: int = 1000,
    ):
        self.bus = bus
        self.stats: Counter[str] = Counter()
        self.events: deque[BusEvent] = deque(maxlen=max_events)
        self.receive_buffer_bytes: int | None = None
        self.kernel_drop_counter = False
        self._last_drops = 0
        self._sock: socket.socket | None = None
        self._filters = tuple(
            (f["can_id"], f["can_mask"], f.get("extended")) for f in can_filters or ()
        )
        if can_filters is not None and _is_socketcan(bus):
            bus.set_filters(can_filters)  # in the kernel; elsewhere here (see recv)
        if _is_socketcan(bus):
            self._sock = bus.socket  # type: ignore[attr-defined]
            self._setup_socket(receive_buffer_bytes)
            from can.interfaces.socketcan.socketcan import dissect_can_frame

            self._dissect = dissect_can_frame

    @property
    def kernel_filtered(self) -> bool:
        """True when the receive filters run in the kernel (SocketCAN)."""
        return bool(getattr(self.bus, "_is_filtered", False)) and self._sock is not None

    def _setup_socket(self, receive_buffer_bytes: int | None) -> None:
        sock = self._sock
        assert sock is not None
        if receive_buffer_bytes:
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, receive_buffer_bytes)
            except OSError:  # needs CAP_NET_ADMIN; the plain option is capped by rmem_max
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        self.receive_buffer_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.kernel_drop_counter = True
        except OSError:
            self.kernel_drop_counter = False
        self._ancillary_size = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)

    def fileno(self) -> int:
        return self.bus.fileno()

    # ---- receive -------------------------------------------------------------------------

    def recv(self, timeout: float | None) -> can.Message | None:
        """The next data frame of ours within ``timeout`` s, or None. Raises :class:`BusLost`.

        Foreign frames (other ids, extended ids) and error frames are counted and skipped,
        and the frames queued behind them are still read: a poll (``timeout`` 0) returns
        None only once the queue is empty, so foreign traffic never hides our frame.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        remaining = timeout
        for _ in range(MAX_SKIPPED_PER_RECV):
            msg = self._recv_one(remaining)
            if msg is None:
                return None
            if msg.is_error_frame:
                self._on_error_frame(msg)
            elif self.kernel_filtered or self._ours(msg):
                self.stats["rx"] += 1
                return msg
            else:
                self.stats["foreign"] += 1
            if deadline is not None:
                remaining = max(0.0, deadline - time.monotonic())
        return None  # a flood: the caller gets its turn back

    def _ours(self, msg: can.Message) -> bool:
        """The receive filters (python-can's semantics), applied here unless in the kernel."""
        if not self._filters:
            return True
        ident, extended = msg.arbitration_id, msg.is_extended_id
        return any(
            (ident & mask) == (can_id & mask) and (ext is None or ext == extended)
            for can_id, mask, ext in self._filters
        )

    def _recv_one(self, timeout: float | None) -> can.Message | None:
        if self._sock is None:
            try:
                return self.bus.recv(timeout)
            except can.CanOperationError as exc:
                raise self._lost(exc) from exc
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None
            frame, ancdata, msg_flags, _addr = self._sock.recvmsg(CANFD_MTU, self._ancillary_size)
        except OSError as exc:
            raise self._lost(exc) from exc
        timestamp = time.time()
        for level, kind, data in ancdata:
            if level != socket.SOL_SOCKET:
                continue
            if kind == SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = struct.unpack_from("@qq", data)
                timestamp = sec + nsec * 1e-9
            elif kind == SO_RXQ_OVFL and len(data) >= 4:
                self._note_drops(struct.unpack_from("@I", data)[0], timestamp)
        can_id, dlc, flags, data = self._dissect(frame)
        extended = bool(can_id & 0x80000000)
        return can.Message(
            timestamp=timestamp,
            channel=getattr(self.bus, "channel", None),
            arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
            is_extended_id=extended,
            is_remote_frame=bool(can_id & 0x40000000),
            is_error_frame=bool(can_id & 0x20000000),
            is_fd=len(frame) == CANFD_MTU,
            is_rx=not bool(msg_flags & socket.MSG_DONTROUTE),
            bitrate_switch=bool(flags & 0x01),
            error_state_indicator=bool(flags & 0x02),
            dlc=dlc,
            data=data,
        )

    def _note_drops(self, total: int, timestamp: float) -> None:
        """SO_RXQ_OVFL: the socket's running count of frames the kernel dropped.

        The kernel attaches it to frames queued after the drops, so a burst of drops shows
        up with the next frame that gets through, not while the queue is still full.
        """
        new = (total - self._last_drops) & 0xFFFFFFFF
        if new:
            self._last_drops = total
            self.stats["rx_kernel_drops"] += new
            self.events.append(BusEvent("rx_kernel_drops", timestamp, f"{new} frames"))

    def _on_error_frame(self, msg: can.Message) -> None:
        self.stats["error_frames"] += 1
        kinds = decode_error_frame(msg)
        for kind in kinds:
            self.stats[kind] += 1
            self.events.append(BusEvent(kind, msg.timestamp, bytes(msg.data).hex()))
        if "bus_off" in kinds:
            raise BusLost("bus_off", "the CAN controller went bus-off (error frame)")

    def _lost(self, exc: Exception) -> Exception:
        code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
        if code is None and isinstance(exc.__cause__, OSError):
            code = exc.__cause__.errno
        if code in _LOST_ERRNOS:
            self.stats["lost"] += 1
            return BusLost("interface_down", str(exc))
        self.stats["lost"] += 1
        return BusLost("error", str(exc))

    # ---- send ----------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> bool:
        """Send one frame; False if the queue was full (ENOBUFS, counted). Raises BusLost."""
        try:
            self.bus.send(msg, timeout)
        except can.CanOperationError as exc:
            code = getattr(exc, "error_code", None)
            if code == errno.ENOBUFS:
                self.stats["tx_enobufs"] += 1
                return False
            if "buffer full" in str(exc).lower():  # python-can: socket not writable in time
                self.stats["tx_buffer_full"] += 1
                return False
            if code in _LOST_ERRNOS:
                raise self._lost(exc) from exc
            self.stats["tx_errors"] += 1
            return False
        self.stats["tx"] += 1
        return True

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> RigBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
