"""The shared-memory ring: order, wrap-around, bounds, drops, torn (not yet visible) records."""

from __future__ import annotations

import os
import random
import sys
import time

import pytest

from hil.mcapio.ring import _W_RCOUNT, _W_RPOS, HEADER_BYTES, Ring, create_memfd


def rings(capacity: int, max_records: int) -> tuple[Ring, Ring]:
    fd = create_memfd(capacity)
    try:
        return Ring(fd, capacity, max_records), Ring(fd, capacity, max_records)
    finally:
        os.close(fd)


def test_items_arrive_in_order_across_many_wrap_arounds() -> None:
    producer, consumer = rings(4096, 1000)
    rnd = random.Random(6)
    sent, got = [], []
    for i in range(3000):
        item = ("/t", i, {"seq": i, "pad": "x" * rnd.randrange(0, 700)})
        if producer.put(item):
            sent.append(item)
        if rnd.random() < 0.3:
            consumer.drain(got.append, limit=rnd.randrange(1, 20))
    while consumer.drain(got.append):
        pass
    assert got == sent
    assert len(sent) + producer.dropped == 3000 and producer.dropped > 0
    assert consumer.dropped == producer.dropped  # the count is in shared memory
    assert producer.depth() == 0


def test_bounded_by_bytes_and_by_records() -> None:
    producer, consumer = rings(1 << 16, 5)
    assert all(producer.put(("/t", i, {})) for i in range(5))
    assert not producer.put(("/t", 5, {})) and producer.dropped == 1
    assert consumer.drain(lambda _: None) == 5
    assert not producer.put(("/t", 0, {"big": b"\0" * (1 << 16)}))  # larger than the ring
    assert producer.dropped == 2


def test_a_record_whose_bytes_are_not_visible_yet_is_read_later() -> None:
    producer, consumer = rings(4096, 100)
    assert producer.put(("/t", 1, {"a": 1}))
    saved = bytes(producer._data[8:12])
    producer._data[8:12] = b"\xff\xff\xff\xff"  # as if the payload had not reached this core yet
    got: list = []
    assert consumer.drain(got.append) == 0 and got == []
    producer._data[8:12] = saved
    assert consumer.drain(got.append) == 1 and got == [("/t", 1, {"a": 1})]


def test_unpicklable_records_are_refused_not_raised() -> None:
    producer, _ = rings(4096, 100)
    assert producer.put(("/t", 1, {"f": lambda: 0})) is False
    assert producer.dropped == 1


def test_ring_memory_is_header_plus_capacity() -> None:
    fd = create_memfd(8192)
    try:
        assert os.fstat(fd).st_size == HEADER_BYTES + 8192
    finally:
        os.close(fd)
    empty = os.memfd_create("x")
    try:
        with pytest.raises(ValueError):
            Ring(empty, 8192, 1)  # an empty file cannot be mapped
    finally:
        os.close(empty)


def test_producers_in_several_threads_never_tear_records() -> None:
    import threading

    producer, consumer = rings(1 << 20, 100_000)
    barrier = threading.Barrier(4)

    def produce(k: int) -> None:
        barrier.wait()
        for i in range(2000):
            assert producer.put(("/t", i, {"thread": k, "i": i, "pad": "y" * (i % 50)}))

    threads = [threading.Thread(target=produce, args=(k,)) for k in range(4)]
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: races show
    try:
        for t in threads:
            t.start()
        got: list = []
        deadline = time.monotonic() + 30
        while any(t.is_alive() for t in threads) or producer.depth():
            consumer.drain(got.append)
            assert time.monotonic() < deadline, "ring stuck: a torn record"
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
    consumer.drain(got.append)
    assert len(got) == 8000
    for k in range(4):
        assert [item[2]["i"] for item in got if item[2]["thread"] == k] == list(range(2000))


def _publish_counters(fd: int, capacity: int, n: int) -> None:
    """A consumer process publishing ever larger read counters ``n`` times, as it does after
    each batch of frames it takes."""
    ring = Ring(fd, capacity, 1 << 20)
    for i in range(1, n + 1):
        ring._consumed(i * 64, i)
    os._exit(0)


def test_the_other_side_never_sees_a_counter_half_written() -> None:
    """The soak's ten lost cycles: ``struct.pack_into`` zero-fills its bytes before writing
    them, so a writer preempted between the two showed the loop read_pos = read_count = 0
    for 10 ms, and the loop took the ring for full. Here a consumer process publishes its
    counters in a tight loop on the other core while this process reads them as the
    producer does: every read of each counter must be a value the consumer wrote, so never
    below the one read before it. With pack_into 1 466 to 2 947 of about 950 000 reads went
    back (three runs)."""
    capacity = 1 << 16
    fd = create_memfd(capacity)
    try:
        reader = Ring(fd, capacity, 1 << 20)
        n = 3_000_000
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            _publish_counters(fd, capacity, n)
    finally:
        os.close(fd)
    words = reader._words
    bad = reads = last_rpos = last_rcount = status = 0
    while True:
        rpos, rcount = words[_W_RPOS], words[_W_RCOUNT]
        done, status = os.waitpid(pid, os.WNOHANG)
        reads += 1
        # each word whole: a value the consumer wrote, so never below the last one read
        if rpos < last_rpos or rcount < last_rcount:
            bad += 1
        last_rpos, last_rcount = rpos, rcount
        if done:
            break
    assert os.waitstatus_to_exitcode(status) == 0
    assert words[_W_RCOUNT] == n and words[_W_RPOS] == n * 64
    assert reads > 0 and bad == 0, f"{bad} of {reads} reads saw a half-written counter"
