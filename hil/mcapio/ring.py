"""A single-producer single-consumer byte ring in shared memory (a memfd both processes map).

A frame is one ``pickle.dumps`` of a *list* of items (one record, or all of a control
cycle's records handed off at once), or a hand-off batch (JSON, :mod:`hil.mcapio.handoff`,
told apart by its first byte), a CRC and two memory copies: no system call, no
waiting. A full ring refuses the whole frame and counts a drop per item. Each frame is
``<u32 length><u32 crc32>`` + payload; the consumer accepts a frame only when its CRC
matches, so a frame whose bytes are not yet visible to the other core (weakly ordered
CPUs) is simply read again a moment later instead of being misread. Counters
(``max_records``, written, read, dropped, durable) count items, not frames.

One consumer (the writer process); producers are the threads of one process, which take
turns through a lock held only for the copy (uncontended: about 0.1 us).

Layout: producer counters at offset 0 (write_pos, write_count, dropped), consumer counters
on their own cache line at 64 (read_pos, read_count, durable, parts), data from 128. ``durable``
is how many records the consumer has written to the kernel (its flushes): after the
consumer died, ``write_count - durable`` records were accepted and are not in the file.

:meth:`Ring.refuse` (the producer, once it knows the consumer is gone) makes every later put
take the existing full-ring path: refused and counted as a drop, at no cost to a put.
"""

from __future__ import annotations

import mmap
import os
import pickle
import struct
import threading
import time
import zlib
from collections.abc import Callable

from hil.mcapio.handoff import decode_batch

HEADER_BYTES = 128
_FRAME = struct.Struct("<II")
# The header's counters, as indexes of 8-byte words (native order: both sides are on one
# machine). Each is read and written as one aligned word through a memoryview cast, never
# with struct.pack_into, which zero-fills its bytes before it writes them: a side preempted
# between the two showed the other zeros for as long as it was off the core (measured in the
# soak: the loop read read_pos = read_count = 0 for 10 ms, saw a full ring and dropped ten
# cycles' records).
_W_WPOS, _W_WCOUNT, _W_DROPPED = 0, 1, 2  # producer: write_pos, write_count, dropped
_W_RPOS, _W_RCOUNT = 8, 9  # consumer, on its own cache line at 64: read_pos, read_count
_W_DURABLE = 10  # records the consumer has handed to the kernel (written at each flush)
_W_PARTS = 11  # log files the consumer has opened (rotation), so a killed one's are known
_PROTOCOL = 5
_dumps = pickle.dumps


def _loads(payload: bytes | memoryview) -> list:
    """A frame's items: pickled (``\x80``, protocol 5), or a hand-off batch (``[``, JSON:
    :mod:`hil.mcapio.handoff`, its records as JSON bytes)."""
    if payload[0] == 0x80:
        return pickle.loads(payload)
    return decode_batch(payload)


def create_memfd(capacity: int) -> int:
    """An anonymous shared-memory file of the ring's size (freed when the last user closes it)."""
    fd = os.memfd_create("hil-mcaplog-ring", os.MFD_CLOEXEC)
    os.ftruncate(fd, HEADER_BYTES + capacity)
    return fd


class Ring:
    """One side of the ring over ``fd``; ``capacity`` data bytes, at most ``max_records`` queued."""

    def __init__(self, fd: int, capacity: int, max_records: int) -> None:
        self.capacity = capacity
        self.max_records = max_records
        self._map = mmap.mmap(fd, HEADER_BYTES + capacity)
        self._buf = memoryview(self._map)
        self._data = self._buf[HEADER_BYTES:]
        self._words = self._buf[:HEADER_BYTES].cast("Q")
        # producer-local copies (the producer is the only writer of these)
        self._wpos = 0
        self._wcount = 0
        self._dropped = 0
        self._lock = threading.Lock()

    def prefault(self) -> None:
        """Touch every page now, so the loop never takes a page fault (a first touch of shared
        memory costs up to milliseconds in a VM) when the ring first reaches it."""
        data = self._data
        for i in range(0, self.capacity, mmap.PAGESIZE):
            data[i] = 0

    # --- producer ----------------------------------------------------------------------
    def put(self, item: object) -> bool:
        """Queue ``item`` (pickled); False (and a counted drop) when full or unpicklable."""
        return self.put_many([item])

    def put_many(self, items: list) -> bool:
        """Queue every item of ``items`` in one frame, or none (each counted as a drop)."""
        try:
            payload = _dumps(items, _PROTOCOL)
        except Exception:  # a log record must never raise into the control loop
            self.count_drops(len(items))
            return False
        return self.push(payload, len(items))

    def push(self, payload: bytes, n_items: int) -> bool:
        """Queue a frame the caller pickled (a list of ``n_items`` items); False when full."""
        with self._lock:  # producers in several threads of one process take turns here
            return self._push_locked(payload, n_items, True)

    def push_wait(self, payload: bytes, n_items: int, timeout_s: float | None) -> bool:
        """Like :meth:`push`, but wait (polling) for space instead of dropping: for producers
        that are not real-time (lockstep sims, offline tools). False on timeout."""
        if len(payload) + 8 > self.capacity or n_items > self.max_records:  # never fits
            self.count_drops(n_items)
            return False
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self._push_locked(payload, n_items, False):
                    return True
            if not self.max_records or (deadline is not None and time.monotonic() >= deadline):
                self.count_drops(n_items)
                return False
            time.sleep(0.0005)

    def _push_locked(self, payload: bytes, n_items: int, count_drop: bool) -> bool:
        n = len(payload)
        size = n + 8
        words = self._words
        rpos, rcount = words[_W_RPOS], words[_W_RCOUNT]
        wpos = self._wpos
        if wpos + size - rpos > self.capacity or self._wcount + n_items - rcount > self.max_records:
            if count_drop:
                self._count_drop_locked(n_items)
            return False
        cap = self.capacity
        start = wpos % cap
        end = start + size
        data = self._data
        if end <= cap:
            _FRAME.pack_into(data, start, n, zlib.crc32(payload))
            data[start + 8 : end] = payload
        else:
            frame = _FRAME.pack(n, zlib.crc32(payload)) + payload
            first = cap - start
            data[start:cap] = frame[:first]
            data[: size - first] = frame[first:]
        self._wpos = wpos + size
        self._wcount += n_items
        words[_W_WCOUNT] = self._wcount
        words[_W_WPOS] = self._wpos  # last: the frame is whole before the consumer sees it
        return True

    def count_drops(self, n: int = 1) -> None:
        """Count ``n`` records the producer refused before they reached the ring."""
        with self._lock:
            self._count_drop_locked(n)

    def _count_drop_locked(self, n: int) -> None:
        self._dropped += n
        self._words[_W_DROPPED] = self._dropped

    def refuse(self) -> None:
        """Refuse (and count as dropped) every later put: the consumer is gone."""
        self.max_records = 0  # the full-ring test ``wcount + n - rcount > max_records`` holds

    @property
    def dropped(self) -> int:
        return self._words[_W_DROPPED]

    @property
    def written(self) -> int:
        """Records the producer has queued (accepted puts)."""
        return self._words[_W_WCOUNT]

    @property
    def durable(self) -> int:
        """Records the consumer has written through to the kernel (see :meth:`set_durable`)."""
        return self._words[_W_DURABLE]

    def set_durable(self, n: int) -> None:
        """Consumer: the first ``n`` records taken are in the file (called after a flush)."""
        self._words[_W_DURABLE] = n

    @property
    def parts(self) -> int:
        """Log files the consumer has opened so far (1 without rotation; 0 before the first)."""
        return self._words[_W_PARTS]

    def set_parts(self, n: int) -> None:
        """Consumer: ``n`` log files opened (published before writing into the n-th)."""
        self._words[_W_PARTS] = n

    def depth(self) -> int:
        """Records queued and not yet taken by the consumer."""
        words = self._words
        return words[_W_WCOUNT] - words[_W_RCOUNT]

    # --- consumer ----------------------------------------------------------------------
    def drain(self, handle: Callable[[object], None], limit: int = 4096) -> int:
        """Hand queued items to ``handle`` one by one, in order; the number handled."""

        def each(items: list) -> None:
            for item in items:
                handle(item)

        return self.drain_frames(each, limit)

    def drain_frames(self, handle_frame: Callable[[list], None], limit: int = 4096) -> int:
        """Hand queued frames (lists of items) to ``handle_frame`` in order until at least
        ``limit`` items were handled (a frame is never split); the number of items."""
        words = self._words
        data = self._data
        cap = self.capacity
        wpos = words[_W_WPOS]
        rpos, rcount = words[_W_RPOS], words[_W_RCOUNT]
        done = frames = 0
        while rpos < wpos and done < limit:
            start = rpos % cap
            if start + 8 <= cap:
                n, crc = _FRAME.unpack_from(data, start)
            else:
                n, crc = _FRAME.unpack(self._read(data, start, 8, cap))
            if n + 8 > wpos - rpos:
                break  # header not visible yet
            first = (start + 8) % cap
            # zero-copy view unless the payload wraps around the end of the ring
            payload = (
                data[first : first + n] if first + n <= cap else self._read(data, first, n, cap)
            )
            if zlib.crc32(payload) != crc:
                break  # bytes not visible yet: read again on the next drain
            items = _loads(payload)
            rpos += n + 8
            rcount += len(items)
            done += len(items)
            frames += 1
            if not frames & 63:  # free the space in batches, not per frame
                self._consumed(rpos, rcount)
            handle_frame(items)
        self._consumed(rpos, rcount)
        return done

    def _consumed(self, rpos: int, rcount: int) -> None:
        """Consumer: publish what it has taken (each word whole: see the layout above)."""
        words = self._words
        words[_W_RCOUNT] = rcount
        words[_W_RPOS] = rpos

    @staticmethod
    def _read(data: memoryview, start: int, n: int, cap: int) -> bytes:
        end = start + n
        if end <= cap:
            return bytes(data[start:end])
        return bytes(data[start:cap]) + bytes(data[: end - cap])

    def close(self) -> None:
        self._words.release()
        self._data.release()
        self._buf.release()
        self._map.close()
