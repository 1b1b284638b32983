"""A single-producer single-consumer byte ring in shared memory (a memfd both processes map).

The control thread's ``put`` is a ``pickle.dumps`` (measured faster than ``marshal`` for a
25-field dict, and exact for numpy scalars), a CRC and two memory copies: no system
call, no lock, no waiting. A full ring refuses the record and counts a drop. Each record is
framed as ``<u32 length><u32 crc32>`` + payload; the consumer accepts a record only when
its CRC matches, so a record whose bytes are not yet visible to the other core (weakly
ordered CPUs) is simply read again a moment later instead of being misread.

One consumer (the writer process); producers are the threads of one process, which take
turns through a lock held only for the copy (uncontended: about 0.1 us).

Layout: producer counters at offset 0 (write_pos, write_count, dropped), consumer counters
on their own cache line at 64 (read_pos, read_count, durable), data from 128. ``durable``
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

HEADER_BYTES = 128
_U64 = struct.Struct("<Q")
_FRAME = struct.Struct("<II")
_PRODUCER = struct.Struct("<QQQ")  # write_pos, write_count, dropped
_CONSUMER = struct.Struct("<QQ")  # read_pos, read_count
_OFF_DROPPED = 16
_OFF_CONSUMER = 64
_OFF_DURABLE = 80  # records the consumer has handed to the kernel (written at each flush)
_PROTOCOL = 5
_dumps = pickle.dumps
_time_ns = time.time_ns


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
        try:
            payload = _dumps(item, _PROTOCOL)
        except Exception:  # a log record must never raise into the control loop
            self._count_drop()
            return False
        return self._push(payload)

    def put_record(self, topic: str, record: dict, log_time_ns: int | None = None) -> bool:
        """``put((topic, log_time_ns or now, record))`` without the caller's extra call level."""
        try:
            payload = _dumps(
                (topic, _time_ns() if log_time_ns is None else log_time_ns, record), _PROTOCOL
            )
        except Exception:
            self._count_drop()
            return False
        return self._push(payload)

    def put_record_wait(
        self, topic: str, record: dict, log_time_ns: int | None, timeout_s: float | None
    ) -> bool:
        """Like :meth:`put_record`, but wait (polling) for space instead of dropping: for
        producers that are not real-time (lockstep sims, offline tools). False on timeout."""
        try:
            payload = _dumps(
                (topic, _time_ns() if log_time_ns is None else log_time_ns, record), _PROTOCOL
            )
        except Exception:
            self._count_drop()
            return False
        if len(payload) + 8 > self.capacity or not self.max_records:  # too big, or refused
            self._count_drop()
            return False
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._push(payload, count_drop=False):
            if not self.max_records or (deadline is not None and time.monotonic() >= deadline):
                self._count_drop()
                return False
            time.sleep(0.0005)
        return True

    def _push(self, payload: bytes, count_drop: bool = True) -> bool:
        with self._lock:  # producers in several threads of one process take turns here
            return self._push_locked(payload, count_drop)

    def _push_locked(self, payload: bytes, count_drop: bool) -> bool:
        n = len(payload)
        size = n + 8
        buf = self._buf
        rpos, rcount = _CONSUMER.unpack_from(buf, _OFF_CONSUMER)
        wpos = self._wpos
        if wpos + size - rpos > self.capacity or self._wcount - rcount >= self.max_records:
            if count_drop:
                self._count_drop_locked()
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
        self._wcount += 1
        _PRODUCER.pack_into(buf, 0, self._wpos, self._wcount, self._dropped)
        return True

    def _count_drop(self) -> None:
        with self._lock:
            self._count_drop_locked()

    def _count_drop_locked(self) -> None:
        self._dropped += 1
        _U64.pack_into(self._buf, _OFF_DROPPED, self._dropped)

    def refuse(self) -> None:
        """Refuse (and count as dropped) every later put: the consumer is gone."""
        self.max_records = 0  # the full-ring test ``wcount - rcount >= max_records`` holds

    @property
    def dropped(self) -> int:
        return _U64.unpack_from(self._buf, _OFF_DROPPED)[0]

    @property
    def written(self) -> int:
        """Records the producer has queued (accepted puts)."""
        return _PRODUCER.unpack_from(self._buf, 0)[1]

    @property
    def durable(self) -> int:
        """Records the consumer has written through to the kernel (see :meth:`set_durable`)."""
        return _U64.unpack_from(self._buf, _OFF_DURABLE)[0]

    def set_durable(self, n: int) -> None:
        """Consumer: the first ``n`` records taken are in the file (called after a flush)."""
        _U64.pack_into(self._buf, _OFF_DURABLE, n)

    def depth(self) -> int:
        """Records queued and not yet taken by the consumer."""
        wcount = _PRODUCER.unpack_from(self._buf, 0)[1]
        return wcount - _CONSUMER.unpack_from(self._buf, _OFF_CONSUMER)[1]

    # --- consumer ----------------------------------------------------------------------
    def drain(self, handle: Callable[[object], None], limit: int = 4096) -> int:
        """Hand up to ``limit`` queued items to ``handle`` in order; the number handled."""
        buf = self._buf
        data = self._data
        cap = self.capacity
        wpos = _PRODUCER.unpack_from(buf, 0)[0]
        rpos, rcount = _CONSUMER.unpack_from(buf, _OFF_CONSUMER)
        done = 0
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
            item = pickle.loads(payload)
            rpos += n + 8
            rcount += 1
            done += 1
            if not done & 63:  # free the space in batches, not per record
                _CONSUMER.pack_into(buf, _OFF_CONSUMER, rpos, rcount)
            handle(item)
        _CONSUMER.pack_into(buf, _OFF_CONSUMER, rpos, rcount)
        return done

    @staticmethod
    def _read(data: memoryview, start: int, n: int, cap: int) -> bytes:
        end = start + n
        if end <= cap:
            return bytes(data[start:end])
        return bytes(data[start:cap]) + bytes(data[: end - cap])

    def close(self) -> None:
        self._data.release()
        self._buf.release()
        self._map.close()
