"""What is in a log: channels, counts, duration, gaps (``hil log info``)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hil.mcapio.reader import LogReader
from hil.mcapio.topics import CONFIG, EVENTS, SEQ_TOPICS

#: Sporadic topics: no time-gap analysis (a jump in a SEQ_TOPICS seq is a skipped deadline).
SPORADIC_TOPICS = (EVENTS, CONFIG)
#: A time gap is an interval longer than this many median intervals (and > MIN_GAP_S).
GAP_FACTOR = 5.0
MIN_GAP_S = 0.002
MAX_LISTED_GAPS = 10


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    count: int = 0
    first_s: float | None = None  # log time, s since the file's first message
    last_s: float | None = None
    rate_hz: float | None = None
    median_interval_ms: float | None = None
    time_gaps: list[tuple[float, float]] = field(default_factory=list)  # (at_s, length_s)
    time_gap_count: int = 0
    seq_gaps: list[tuple[int, int]] = field(default_factory=list)  # (first missing, count)
    seq_missing: int = 0


@dataclass
class LogInfo:
    path: str
    complete: bool
    bytes: int
    start_ns: int | None
    duration_s: float
    channels: list[ChannelInfo]
    metadata: dict[str, dict[str, str]]
    dropped: int | None
    recovery_note: str = ""
    chunks_bad: int = 0  # chunks skipped (CRC, decompression or framing failure)
    messages_lost: dict[str, int] = field(default_factory=dict)  # in those chunks, by topic

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    def format(self) -> str:
        lines = [
            f"file:     {self.path} ({self.bytes} bytes, "
            f"{'finished' if self.complete else 'UNFINISHED: read through recovery'})",
        ]
        hil = self.metadata.get("hil", {})
        if hil:
            lines.append(
                f"written:  hil {hil.get('project_version', '?')} git {hil.get('git_revision') or '?'} "
                f"on {hil.get('host', '?')} ({hil.get('cpu', '?')}), Python {hil.get('python', '?')}, "
                f"numpy {hil.get('numpy', '?')} ({hil.get('blas', '?')}), started {hil.get('started_utc', '?')}"
            )
        lines.append(f"duration: {self.duration_s:.3f} s of log time")
        if self.dropped is not None:
            lines.append(f"dropped:  {self.dropped} records (log queue full)")
        lines.append("")
        lines.append(f"{'topic':<16} {'schema':<14} {'count':>9} {'rate Hz':>9} {'gaps':>6}")
        for c in self.channels:
            rate = f"{c.rate_hz:9.1f}" if c.rate_hz else f"{'-':>9}"
            gaps = c.time_gap_count + len(c.seq_gaps)
            lines.append(f"{c.topic:<16} {c.schema:<14} {c.count:>9} {rate} {gaps:>6}")
        for c in self.channels:
            if c.seq_missing:
                listed = ", ".join(f"seq {a}..{a + n - 1}" for a, n in c.seq_gaps[:MAX_LISTED_GAPS])
                more = " ..." if len(c.seq_gaps) > MAX_LISTED_GAPS else ""
                lines.append(
                    f"{c.topic}: {c.seq_missing} seq missing in {len(c.seq_gaps)} gaps: {listed}{more}"
                )
            if c.time_gap_count:
                listed = ", ".join(
                    f"{length * 1e3:.1f} ms at {at:.3f} s" for at, length in c.time_gaps
                )
                more = " ..." if c.time_gap_count > len(c.time_gaps) else ""
                lines.append(
                    f"{c.topic}: {c.time_gap_count} time gaps > {GAP_FACTOR:g}x the median interval: {listed}{more}"
                )
        if self.recovery_note:
            lines.append("")
            lines.append(self.recovery_note)
        return "\n".join(lines)


def _seq_gaps(seqs: np.ndarray) -> tuple[list[tuple[int, int]], int]:
    if seqs.size < 2:
        return [], 0
    d = np.diff(seqs)
    idx = np.nonzero(d > 1)[0]
    gaps = [(int(seqs[i] + 1), int(d[i] - 1)) for i in idx]
    return gaps, int((d[idx] - 1).sum())


def log_info(path: str | Path) -> LogInfo:
    """Scan ``path`` once (finished or not) and summarise it."""
    reader = LogReader(path)
    channels = reader.channels()
    times: dict[str, list[int]] = {}
    seqs: dict[str, list[int]] = {}
    drop_events = 0
    for m in reader.messages():
        times.setdefault(m.topic, []).append(m.log_time_ns)
        if m.topic in SEQ_TOPICS:
            seq = m.record().get("seq")
            if isinstance(seq, int):
                seqs.setdefault(m.topic, []).append(seq)
        elif m.topic == "/hil/events" and b"log queue full" in m.data:
            drop_events += 1
    all_t = [t for ts in times.values() for t in ts]
    start = min(all_t) if all_t else None
    duration = (max(all_t) - start) / 1e9 if all_t else 0.0
    infos = []
    for topic in sorted(set(channels) | set(times)):
        schema = channels.get(topic, ("", {}))[0]
        ts = np.array(times.get(topic, []), dtype=np.int64)
        ci = ChannelInfo(topic, schema, int(ts.size))
        if ts.size and start is not None:
            ci.first_s = (int(ts.min()) - start) / 1e9
            ci.last_s = (int(ts.max()) - start) / 1e9
        if ts.size >= 2:
            span = (ts.max() - ts.min()) / 1e9
            ci.rate_hz = (ts.size - 1) / span if span > 0 else None
            dt = np.diff(np.sort(ts)) / 1e9
            med = float(np.median(dt))
            ci.median_interval_ms = med * 1e3
            if topic not in SPORADIC_TOPICS:
                limit = max(GAP_FACTOR * med, MIN_GAP_S)
                at = np.nonzero(dt > limit)[0]
                ci.time_gap_count = int(at.size)
                sorted_ts = np.sort(ts)
                ci.time_gaps = [
                    ((int(sorted_ts[i]) - start) / 1e9, float(dt[i])) for i in at[:MAX_LISTED_GAPS]
                ]
        if topic in seqs:
            ci.seq_gaps, ci.seq_missing = _seq_gaps(np.array(seqs[topic], dtype=np.int64))
        infos.append(ci)
    meta = reader.metadata()
    close = meta.get("hil.log_close", {})
    dropped = int(close["dropped"]) if "dropped" in close else (drop_events or None)
    note = ""
    rep = reader.report
    damaged = rep is not None and (rep.chunks_bad or rep.bad_records or rep.skipped_bytes)
    if rep is not None and (not reader.complete or damaged):
        note = rep.summary() + "\n  write a valid copy with: hil log recover " + str(path)
    size = Path(path).stat().st_size
    return LogInfo(
        str(path),
        reader.complete,
        size,
        start,
        duration,
        infos,
        meta,
        dropped,
        note,
        chunks_bad=rep.chunks_bad if rep else 0,
        messages_lost=dict(rep.messages_lost) if rep else {},
    )
