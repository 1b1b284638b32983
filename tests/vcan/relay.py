"""A fault-injecting CAN relay between two SocketCAN interfaces (test code, not the product).

``python tests/vcan/relay.py --a vcan0 --b vcan1 --control SOCK --actions FILE``

Side ``a`` is the daemon's bus, side ``b`` the emulator's; every frame read on one side is
sent on the other (``a2b``, ``b2a``), unless a rule for its direction and CAN id says
otherwise:

- ``drop``: a seeded rate; each hit drops ``burst`` frames in a row (default 1);
- ``delay_s``: held that long (a fraction of the daemon's period), then sent;
- ``duplicate``: a rate; a hit sends the frame twice;
- ``reorder``: a rate; a hit holds the frame until the next frame of the same direction
  and id has gone (or ``hold_s`` has passed), so the two arrive swapped.

Injections put frames of its own on a side: ``random`` (random standard ids and DLCs, ids
in ``exclude`` left out) or ``counter`` (a fixed id whose first two bytes count up: a
second master's SYNC). Taps note a frame of a direction and id whenever its bytes under a
mask change (the emulator's ENCODER status, the COMMAND's mode and enable).

Everything it does (dropped, delayed, duplicated, reordered, injected, tapped) is one JSON
line in the actions file, stamped with CLOCK_MONOTONIC ns (the clock of the daemon's
``t_*_ns`` in the same machine); counts per direction and id go back on the control socket
(a Unix stream socket, one JSON request line, one JSON answer line) and to stdout at exit.
Only the standard library: it starts fast in a slow VM, and knows no protocol but CAN.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import heapq
import json
import os
import random
import select
import signal
import socket
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: id, dlc, pad, data
EFF_FLAG, RTR_FLAG, ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
SIDES = ("a", "b")
OTHER = {"a": "b", "b": "a"}
IDLE_WAIT_S = 0.05


@dataclass
class Rule:
    """What happens to the frames of one direction and CAN id."""

    direction: str
    can_id: int
    drop: float = 0.0
    burst: int = 1
    delay_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    hold_s: float = 1.0
    burst_left: int = 0
    #: its own draws: the i-th frame through a rule meets the i-th draw of the seed, whatever
    #: else the relay does meanwhile
    rng: random.Random = field(default_factory=random.Random)

    @classmethod
    def from_json(cls, d: dict, seed: int = 0) -> Rule:
        known = {"dir", "id", "drop", "burst", "delay_s", "duplicate", "reorder", "hold_s"}
        unknown = set(d) - known
        if unknown or d.get("dir") not in ("a2b", "b2a"):
            raise ValueError(f"rule {d}: keys {sorted(known)}, dir a2b or b2a")
        return cls(
            d["dir"],
            int(d["id"]),
            float(d.get("drop", 0.0)),
            max(1, int(d.get("burst", 1))),
            float(d.get("delay_s", 0.0)),
            float(d.get("duplicate", 0.0)),
            float(d.get("reorder", 0.0)),
            float(d.get("hold_s", 1.0)),
            rng=random.Random(f"{seed}:{d['dir']}:{int(d['id'])}"),
        )


@dataclass
class Injection:
    """Frames of the relay's own on a side, at a rate."""

    side: str
    kind: str  # random or counter
    rate_hz: float
    can_id: int = 0
    start: int = 0
    exclude: frozenset[int] = frozenset()
    next_s: float = 0.0
    sent: int = 0

    @classmethod
    def from_json(cls, d: dict, now_s: float) -> Injection:
        if d.get("side") not in ("a", "b", "both") or d.get("kind") not in ("random", "counter"):
            raise ValueError(f"injection {d}: side a, b or both; kind random or counter")
        return cls(
            d["side"],
            d["kind"],
            float(d["rate_hz"]),
            int(d.get("id", 0)),
            int(d.get("start", 0)),
            frozenset(int(i) for i in d.get("exclude", ())),
            now_s,
        )


@dataclass
class Tap:
    """Note a frame when its bytes under ``mask`` differ from the last one noted."""

    direction: str
    can_id: int
    mask: bytes
    last: bytes | None = None


@dataclass
class Relay:
    """The forwarding state: sockets, rules, held frames, counters (one thread)."""

    socks: dict[str, socket.socket]
    actions: object  # a text file
    rng: random.Random  # the random flood's
    seed: int = 0  # each rule's draws
    rules: dict[tuple[str, int], Rule] = field(default_factory=dict)
    injections: list[Injection] = field(default_factory=list)
    taps: dict[tuple[str, int], Tap] = field(default_factory=dict)
    delayed: list[tuple[float, int, str, int, bytes]] = field(default_factory=list)
    held: dict[tuple[str, int], tuple[float, bytes]] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    _tie: int = 0

    # ---- the log of actions -------------------------------------------------------------

    def note(self, action: str, direction: str, can_id: int, data: bytes) -> None:
        self.counts[f"{direction}:{can_id:#x}:{action}"] += 1
        line = {"t_ns": time.monotonic_ns(), "action": action, "dir": direction}
        line.update(id=can_id, data=data.hex())
        self.actions.write(json.dumps(line) + "\n")

    # ---- forwarding ---------------------------------------------------------------------

    def send(self, side: str, can_id: int, data: bytes) -> None:
        frame = CAN_FRAME.pack(can_id, len(data), data.ljust(8, b"\0"))
        try:
            self.socks[side].send(frame)
        except OSError as exc:  # ENETDOWN (link down), ENOBUFS (queue full): counted
            self.counts[f"send_error:{side}:{errno.errorcode.get(exc.errno, exc.errno)}"] += 1

    def forward(self, direction: str, can_id: int, data: bytes, now_s: float) -> None:
        """One frame read on the source side of ``direction``, through its rule."""
        self.counts[f"{direction}:{can_id:#x}:in"] += 1
        if direction == "b2a":  # what the emulator said, before any rule
            self._tap(direction, can_id, data)
        rule = self.rules.get((direction, can_id))
        if rule is None:
            self._out(direction, can_id, data)
            return
        if rule.burst_left > 0 or (rule.drop and rule.rng.random() < rule.drop):
            rule.burst_left = (rule.burst_left or rule.burst) - 1
            self.note("drop", direction, can_id, data)
            return
        if rule.delay_s > 0:
            self.note("delay", direction, can_id, data)
            self._tie += 1
            heapq.heappush(self.delayed, (now_s + rule.delay_s, self._tie, direction, can_id, data))
            return
        key = (direction, can_id)
        if rule.reorder and key not in self.held and rule.rng.random() < rule.reorder:
            self.note("reorder", direction, can_id, data)
            self.held[key] = (now_s + rule.hold_s, data)
            return
        self._out(direction, can_id, data)
        if rule.duplicate and rule.rng.random() < rule.duplicate:
            self.note("duplicate", direction, can_id, data)
            self._out(direction, can_id, data)

    def deliver(self, direction: str, can_id: int, data: bytes) -> None:
        """Send on the destination side; an a2b tap notes what the emulator was given."""
        self.send(direction[2], can_id, data)
        self.counts[f"{direction}:{can_id:#x}:out"] += 1
        if direction == "a2b":
            self._tap(direction, can_id, data)

    def _out(self, direction: str, can_id: int, data: bytes) -> None:
        self.deliver(direction, can_id, data)
        held = self.held.pop((direction, can_id), None)
        if held is not None:  # the one held back goes after this one
            self.deliver(direction, can_id, held[1])

    def _tap(self, direction: str, can_id: int, data: bytes) -> None:
        tap = self.taps.get((direction, can_id))
        if tap is None:
            return
        masked = bytes(x & m for x, m in zip(data.ljust(8, b"\0"), tap.mask, strict=True))
        if masked != tap.last:
            tap.last = masked
            self.note("tap", direction, can_id, data)

    # ---- timers -------------------------------------------------------------------------

    def due(self, now_s: float) -> None:
        """Delayed frames whose time has come, reordered ones held too long, injections."""
        while self.delayed and self.delayed[0][0] <= now_s:
            _, _, direction, can_id, data = heapq.heappop(self.delayed)
            self.deliver(direction, can_id, data)
        for key, (until, data) in list(self.held.items()):
            if until <= now_s:
                del self.held[key]
                self.deliver(*key, data)
        for inj in self.injections:
            while inj.next_s <= now_s:
                inj.next_s += 1.0 / inj.rate_hz
                self._inject(inj)

    def _inject(self, inj: Injection) -> None:
        if inj.kind == "counter":
            can_id, data = inj.can_id, ((inj.start + inj.sent) % 65536).to_bytes(2, "little")
        else:
            can_id = self.rng.randrange(0x800)
            while can_id in inj.exclude:
                can_id = self.rng.randrange(0x800)
            data = self.rng.randbytes(self.rng.randrange(9))
        inj.sent += 1
        for side in SIDES if inj.side == "both" else (inj.side,):
            self.send(side, can_id, data)
            if inj.kind == "counter":  # a flood is only counted: a line each would cost more
                self.note("inject", f"to{side}", can_id, data)
            else:
                self.counts[f"to{side}:random:inject"] += 1

    def next_wait(self, now_s: float) -> float:
        times = [d[0] for d in self.delayed[:1]] + [h[0] for h in self.held.values()]
        times += [i.next_s for i in self.injections]
        return max(0.0, min([now_s + IDLE_WAIT_S, *times]) - now_s)

    # ---- control ------------------------------------------------------------------------

    def configure(self, req: dict) -> None:
        """``set``: replace the rules, injections and taps with the request's."""
        now_s = time.monotonic()
        rules = [Rule.from_json(d, self.seed) for d in req.get("rules", [])]
        self.rules = {(r.direction, r.can_id): r for r in rules}
        self.injections = [Injection.from_json(d, now_s) for d in req.get("inject", [])]
        taps = {}
        for d in req.get("taps", []):
            taps[(d["dir"], int(d["id"]))] = Tap(
                d["dir"], int(d["id"]), bytes.fromhex(d["mask"]).ljust(8, b"\0")
            )
        for key, old in self.taps.items():  # a tap kept goes on from what it last noted
            if key in taps:
                taps[key].last = old.last
        self.taps = taps
        self.actions.write(json.dumps({"t_ns": time.monotonic_ns(), "action": "set", **req}) + "\n")

    def answer(self, req: dict) -> dict:
        op = req.get("op")
        if op == "set":
            self.configure(req)
        elif op not in ("snapshot", "quit"):
            return {"ok": False, "error": f"op {op!r}: set, snapshot or quit"}
        self.actions.flush()
        return {"ok": True, "t_ns": time.monotonic_ns(), "counts": dict(self.counts)}


def open_side(channel: str) -> socket.socket:
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind((channel,))
    s.setblocking(False)
    return s


def read_side(relay: Relay, side: str) -> None:
    """Every frame queued on ``side``, forwarded to the other."""
    sock = relay.socks[side]
    direction = f"{side}2{OTHER[side]}"
    while True:
        try:
            frame = sock.recv(CAN_FRAME.size)
        except BlockingIOError:
            return
        except OSError as exc:  # ENETDOWN while the link is down: the socket stays bound
            relay.counts[f"recv_error:{side}:{errno.errorcode.get(exc.errno, exc.errno)}"] += 1
            return
        can_id, dlc, data = CAN_FRAME.unpack(frame)
        if can_id & (ERR_FLAG | RTR_FLAG):
            relay.counts[f"{direction}:special"] += 1
            continue
        relay.forward(direction, can_id, data[: min(dlc, 8)], time.monotonic())


def serve_control(relay: Relay, listener: socket.socket) -> bool:
    """One request on the control socket; False when it asked the relay to quit."""
    conn, _ = listener.accept()
    with conn:
        conn.settimeout(5.0)
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = conn.recv(65536)
            if not chunk:
                break
            buf += chunk
        try:
            req = json.loads(buf)
            reply = relay.answer(req)
        except (ValueError, KeyError, TypeError) as exc:
            req, reply = {}, {"ok": False, "error": str(exc)}
        conn.sendall(json.dumps(reply).encode() + b"\n")
    return req.get("op") != "quit"


def run(args: argparse.Namespace) -> int:
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(args.control)
    listener.bind(args.control)
    listener.listen(4)
    with open(args.actions, "w") as actions:
        relay = Relay(
            {s: open_side(c) for s, c in zip(SIDES, (args.a, args.b), strict=True)},
            actions,
            random.Random(args.seed),
            args.seed,
        )
        fds = {relay.socks["a"].fileno(): "a", relay.socks["b"].fileno(): "b"}
        while not stop:
            wait = relay.next_wait(time.monotonic())
            try:
                ready, _, _ = select.select([*relay.socks.values(), listener], [], [], wait)
            except InterruptedError:
                continue
            for r in ready:
                if r is listener:
                    if not serve_control(relay, listener):
                        stop.append(1)
                else:
                    read_side(relay, fds[r.fileno()])
            relay.due(time.monotonic())
        print(json.dumps({"relay": "stopped", "counts": dict(relay.counts)}), flush=True)
    listener.close()
    os.unlink(args.control)
    return 0


# ---- the test's side --------------------------------------------------------------------


def request(control: str | Path, req: dict, timeout_s: float = 60.0) -> dict:
    """One request to a running relay; its answer (``counts``, ``t_ns``)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(control))
        s.sendall(json.dumps(req).encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    reply = json.loads(buf)
    if not reply.get("ok"):
        raise RuntimeError(f"relay refused {req}: {reply.get('error')}")
    return reply


def read_actions(path: str | Path, t0_ns: int = 0, t1_ns: int | None = None) -> list[dict]:
    """The actions file's lines stamped within [t0_ns, t1_ns), data as bytes."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            a = json.loads(line)
        except ValueError:  # a line being written
            continue
        if a["t_ns"] < t0_ns or (t1_ns is not None and a["t_ns"] >= t1_ns):
            continue
        if "data" in a:
            a["data"] = bytes.fromhex(a["data"])
        out.append(a)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="side a: the daemon's interface")
    p.add_argument("--b", required=True, help="side b: the emulator's interface")
    p.add_argument("--control", required=True, help="Unix socket for requests")
    p.add_argument("--actions", required=True, help="JSON lines: what the relay did")
    p.add_argument("--seed", type=int, default=13, help="seed of the rates and random frames")
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
