"""The synchronous MCAP file core: channels per topic, JSON messages, time-bounded chunks.

Used by the writer process and thread (:mod:`hil.mcapio.sink`), by the in-loop baseline of
the benchmark, and by the python-can ``.mcap`` plugin. It is not thread-safe and does disk
I/O: never call it from the control thread.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import IO, Any

from hil.mcapio import schemas
from hil.mcapio.mcapwriter import ZSTD_LEVEL, LeanWriter

PROFILE = ""  # plain JSON/jsonschema file, no ROS profile
LIBRARY = "hil-fo mcaplog"
#: A chunk also closes when it grows past this many uncompressed bytes.
CHUNK_SIZE_BYTES = 1024 * 1024


class McapFile:
    """One open MCAP file. ``write`` serialises and appends; chunks close by size or time.

    ``flush_interval_s`` bounds what a SIGKILL can lose: :meth:`maybe_flush` (called by
    ``write`` and by the writer's idle loop) closes the open chunk and hands it to the
    kernel once it is that old.
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        compression: str = "zstd",
        flush_interval_s: float = 0.5,
        chunk_size: int = CHUNK_SIZE_BYTES,
        metadata: dict[str, dict[str, str]] | None = None,
        zstd_level: int = ZSTD_LEVEL,
    ) -> None:
        self._stream = stream
        self._writer = LeanWriter(
            stream, chunk_size=chunk_size, compression=compression, zstd_level=zstd_level
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self.flush_interval_s = flush_interval_s
        self._clock = time.monotonic
        self._oldest_unflushed: float | None = None
        #: called after each :meth:`flush` (the writer process publishes what is on disk)
        self.on_flush: Callable[[], None] | None = None
        self.counts: dict[str, int] = {}
        self.finished = False
        from hil.mcapio.meta import with_log_record

        for name, data in with_log_record(metadata).items():  # hil.log first
            self.add_metadata(name, data)
        self._writer.flush()  # header and metadata on disk at once: the file is "open" to others

    def channel(self, topic: str) -> int:
        """The channel id of ``topic``, registering it and its schema on first use."""
        cid = self._channels.get(topic)
        if cid is None:
            schema = schemas.schema_for(topic)
            sid = self._writer.register_schema(
                name=schema.get("title", topic),
                encoding=schemas.SCHEMA_ENCODING,
                data=json.dumps(schema, separators=(",", ":")).encode(),
            )
            cid = self._writer.register_channel(
                topic=topic, message_encoding=schemas.MESSAGE_ENCODING, schema_id=sid
            )
            self._channels[topic] = cid
            self.counts[topic] = 0
        return cid

    def write(
        self, topic: str, record: dict, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Serialise ``record`` as JSON (non-finite -> null + flag) and append it."""
        self.write_encoded(topic, schemas.encode(record), log_time_ns, publish_time_ns)

    def write_encoded(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        cid = self._channels.get(topic) or self.channel(topic)
        n = self.counts[topic]
        self._writer.add_message(
            cid,
            log_time_ns,
            data,
            log_time_ns if publish_time_ns is None else publish_time_ns,
            n & 0xFFFFFFFF,
        )
        self.counts[topic] = n + 1
        if self._oldest_unflushed is None:
            self._oldest_unflushed = self._clock()
        else:
            self.maybe_flush()

    def write_encoded_many(self, items: list[tuple[str, int, bytes]]) -> None:
        """:meth:`write_encoded` for each ``(topic, log_time_ns, data)``, in one call; a bad
        value (struct.error, TypeError) raises before anything is written."""
        self._writer.add_messages(items, self._channels, self.channel, self.counts)
        if self._oldest_unflushed is None:
            self._oldest_unflushed = self._clock()
        else:
            self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Close the open chunk if it is older than ``flush_interval_s``; True if it did."""
        t0 = self._oldest_unflushed
        if t0 is not None and self._clock() - t0 >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def seconds_to_flush(self) -> float | None:
        """How long until the open chunk is due (None: nothing unflushed)."""
        t0 = self._oldest_unflushed
        if t0 is None:
            return None
        return max(0.0, self.flush_interval_s - (self._clock() - t0))

    def flush(self) -> None:
        """Write the open chunk and its message index and flush the stream to the kernel."""
        self._writer.flush()
        self._oldest_unflushed = None
        if self.on_flush is not None:
            self.on_flush()

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        self._writer.add_metadata(name, {str(k): _meta_str(v) for k, v in data.items()})

    def finish(self) -> None:
        """Close the last chunk and write the summary, footer and closing magic."""
        if self.finished:
            return
        self._writer.finish()
        self._final_bytes = self._writer.tell()
        self.finished = True

    def close_stream(self) -> None:
        """Close the underlying stream (after :meth:`finish`; idempotent)."""
        self._stream.close()

    def tell(self) -> int:
        """Bytes written so far (the file's size once finished, even after its stream closed)."""
        return self._final_bytes if self.finished else self._writer.tell()


def _meta_str(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v)
