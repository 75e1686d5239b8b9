"""What a recording holds: ``hexfault mcap info``."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mcap.reader import SeekingReader
from mcap.records import Channel, Schema

from hexfault.runtime.jsonschema_rules import foxglove_schema_problems
from hexfault.runtime.recording import (
    JSON_ENCODING,
    SCHEMA_ENCODING,
    StreamResult,
    check_mcap,
    iter_file,
)


@dataclass
class ChannelInfo:
    """One channel's summary in :func:`info`."""

    topic: str
    message_encoding: str
    schema: str
    messages: int
    foxglove_problem: str = ""  # why Foxglove/Lichtblick would drop this JSON channel


def _foxglove_problem(message_encoding: str, schema: Schema | None) -> str:
    """The first reason Foxglove's JSON-Schema parser rejects a JSON channel ("" = none)."""
    if message_encoding != JSON_ENCODING or schema is None or schema.encoding != SCHEMA_ENCODING:
        return ""
    problems = foxglove_schema_problems(schema.data, schema.name)
    return problems[0] if problems else ""


@dataclass
class FileInfo:
    """What ``hexfault mcap info`` prints."""

    path: str
    finished: bool
    messages: int
    start_ns: int | None
    end_ns: int | None
    chunks: int | None
    channels: list[ChannelInfo]
    error: str | None = None
    damage: str = ""  # StreamResult.describe() when the chunks were read ("" = none found)
    verified: bool = False  # every chunk was decompressed and CRC-checked

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["channels"] = [c.__dict__ for c in self.channels]
        return d


def info(path: str | Path, verify: bool = False) -> FileInfo:
    """Channels, message counts and time range; uses the summary when the file has one (fast,
    does not look inside the chunks), otherwise, or with ``verify``, reads every chunk."""
    path = check_mcap(path)
    summary = None
    try:
        with open(path, "rb") as f:
            summary = None if verify else SeekingReader(f).get_summary()
    except Exception:  # noqa: BLE001 - no footer / truncated: fall back to streaming
        summary = None
    if summary is not None and summary.statistics is not None:
        st = summary.statistics
        chans = [
            ChannelInfo(c.topic, c.message_encoding,
                        summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                        st.channel_message_counts.get(cid, 0),
                        _foxglove_problem(c.message_encoding, summary.schemas.get(c.schema_id)))
            for cid, c in sorted(summary.channels.items())
        ]
        return FileInfo(str(path), True, st.message_count,
                        st.message_start_time if st.message_count else None,
                        st.message_end_time if st.message_count else None,
                        st.chunk_count, chans)
    result = StreamResult()
    counts: Counter[int] = Counter()
    seen: dict[int, tuple[Channel, Schema | None]] = {}
    start = end = None
    for schema, channel, msg in iter_file(path, result):
        counts[channel.id] += 1
        seen.setdefault(channel.id, (channel, schema))
        start = msg.log_time if start is None else min(start, msg.log_time)
        end = msg.log_time if end is None else max(end, msg.log_time)
    chans = [ChannelInfo(c.topic, c.message_encoding, s.name if s else "", counts[cid],
                         _foxglove_problem(c.message_encoding, s))
             for cid, (c, s) in sorted(seen.items())]
    return FileInfo(str(path), result.finished, result.messages, start, end,
                    result.complete_chunks, chans, result.error, result.describe(), True)


def format_info(fi: FileInfo) -> str:
    """Human-readable :class:`FileInfo`."""
    lines = [f"file:      {fi.path}"]
    lines.append("state:     " + ("finished (footer present)" if fi.finished else
                                  "UNFINISHED (no footer; run `hexfault mcap recover`)"))
    if fi.start_ns is not None and fi.end_ns is not None:
        dur = (fi.end_ns - fi.start_ns) / 1e9
        t0 = datetime.fromtimestamp(fi.start_ns / 1e9, timezone.utc).isoformat()
        lines.append(f"time:      {t0} + {dur:.3f} s")
    lines.append(f"messages:  {fi.messages}")
    if fi.chunks is not None:
        lines.append(f"chunks:    {fi.chunks}" + ("" if fi.finished else " complete"))
    if fi.damage:
        lines.append(f"damage:    {fi.damage}")
    elif fi.verified:
        lines.append("damage:    none (every chunk decompressed, CRC checked)")
    if fi.error:
        lines.append(f"problem:   {fi.error}")
    lines.append(f"channels:  {len(fi.channels)}")
    width = max([len(c.topic) for c in fi.channels] + [5])
    for c in fi.channels:
        lines.append(f"  {c.topic:<{width}}  {c.messages:>9}  {c.message_encoding:<8} {c.schema}")
    bad = [c for c in fi.channels if c.foxglove_problem]
    if bad:
        lines.append(f"foxglove:  {len(bad)} JSON channel(s) Foxglove/Lichtblick cannot parse "
                     "(recorded before the v2 schemas?):")
        lines += [f"  {c.topic}: {c.foxglove_problem}" for c in bad]
    return "\n".join(lines)
