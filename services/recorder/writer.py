"""The MCAP writer of the recorder (layout: :mod:`hexfault.runtime.recording`)."""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from hexfault.errors import PayloadError
from hexfault.runtime import foxglove_view, keys, limits, messages, recording, recovery
from hexfault.runtime.recording import (
    DEFAULT_CHUNK_SIZE,
    JSON_ENCODING,
    JSON_SUFFIX,
    LIBRARY,
    META_ENCODING,
    META_KEY,
    META_KIND,
    MSGPACK_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    topic_kind,
)

log = logging.getLogger("hexfault.recorder")

JSON_TOPICS_DEFAULT = recording.JSON_TOPICS_DEFAULT
MISSED_LOG_INTERVAL_S = 10.0
"""At most one warning per stream this often about samples missing from it, s (the count of
the ones in between goes into the next warning; every one is in ``WriterStats.missed``)."""
#: ``hexfault_kind`` metadata of the channels of the Foxglove views (not replayed).
FOXGLOVE_KIND = "foxglove"
_WALL_FIELDS = ("t_decided_ns", "t_ingest_ns", "t_ns")


def _message_encoding(zenoh_encoding: str) -> str:
    mime = zenoh_encoding.partition(";")[0]
    return MSGPACK_ENCODING if mime == messages.MSGPACK else (mime or "application/octet-stream")


@dataclass
class WriterStats:
    """Counts of one recording (all files)."""

    messages: int = 0
    json_messages: int = 0
    undecodable: int = 0
    foxglove_messages: int = 0
    files: list[Path] = field(default_factory=list)
    #: ``messages`` when a chunk was last closed (flushed to the file): the first that many
    #: recorded samples are on disk.
    flushed_messages: int = 0
    #: Payloads not recorded, by reason (:data:`hexfault.runtime.limits.REJECT_REASONS`).
    rejected: Counter[str] = field(default_factory=Counter)
    #: Samples missing from each robot's regular telemetry and feature streams, by topic
    #: (holes in their sample time: :class:`hexfault.runtime.recovery.StreamGaps`). A router
    #: drops what a recorder that stopped reading cannot take; this says how much.
    missed: Counter[str] = field(default_factory=Counter)


class RecordingWriter:
    """Write received Zenoh samples into a series of MCAP files under ``out_dir``.

    Not thread-safe: one writer thread owns it. Files are named
    ``<prefix>-<UTC start YYYYmmddTHHMMSSZ>-<index:04d>.mcap`` and split when one exceeds
    ``max_bytes`` or ``max_seconds`` (None: no limit). ``close()`` finishes the current file
    (footer, summary) and is idempotent. With ``foxglove``, the Foxglove views of
    :class:`~hexfault.runtime.foxglove_view.FoxgloveView` (3D scene, fault log) are written
    beside the samples, protobuf with the schemas foxglove-sdk publishes.
    """

    def __init__(
        self,
        out_dir: str | Path,
        prefix: str = "hexfault",
        max_bytes: int | None = None,
        max_seconds: float | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: float = 1.0,
        json_topics: tuple[str, ...] | None = JSON_TOPICS_DEFAULT,
        compression: CompressionType = CompressionType.ZSTD,
        foxglove: bool = True,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.max_bytes = max_bytes
        self.max_seconds = max_seconds
        self.chunk_size = chunk_size
        self.flush_interval_s = flush_interval_s
        self.json_topics = frozenset(json_topics or ())
        self.compression = compression
        self.stats = WriterStats()
        self._gaps = recovery.StreamGaps()
        self._stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        self._index = 0
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], tuple[int, int | None]] = {}
        self._seq: Counter[int] = Counter()
        self._opened_at = 0.0
        self._last_flush = 0.0
        self._unflushed = 0
        self._closed = False
        self._view = foxglove_view.FoxgloveView() if foxglove else None
        self._derived: dict[str, int] = {}
        self._missed_unlogged: Counter[str] = Counter()
        self._missed_logged_at: dict[str, float] = {}

    # -- files -----------------------------------------------------------------------------
    @property
    def current_path(self) -> Path | None:
        """The file being written, or None before the first message / after close."""
        return self.stats.files[-1] if self._writer is not None else None

    def _open_next(self) -> None:
        self._finish_current()
        self._index += 1
        path = self.out_dir / f"{self.prefix}-{self._stamp}-{self._index:04d}.mcap"
        self._file = open(path, "wb")  # noqa: SIM115 - closed in _finish_current
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=self.compression)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas.clear()
        self._channels.clear()
        self._derived.clear()
        self._seq.clear()
        self._opened_at = time.monotonic()
        self._last_flush = self._opened_at
        self._unflushed = 0
        self.stats.files.append(path)
        log.info("recording to %s", path)

    def _finish_current(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
            self.stats.flushed_messages = self.stats.messages
        if self._file is not None:
            self._file.close()
            self._file = None

    def close(self) -> None:
        """Finish the current file (footer and summary written). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._finish_current()

    # -- records -------------------------------------------------------------------------------
    def _schema_id(self, name: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            assert self._writer is not None
            sid = self._writer.register_schema(
                name=name, encoding=SCHEMA_ENCODING, data=messages.json_schema_bytes(name)
            )
            self._schemas[name] = sid
        return sid

    def _channel_ids(self, key: str, encoding: str, schema: str | None) -> tuple[int, int | None]:
        ids = self._channels.get((key, encoding))
        if ids is None:
            assert self._writer is not None
            known = schema in messages.SCHEMAS
            sid = self._schema_id(schema) if known else 0
            meta = {META_KEY: key, META_ENCODING: encoding}
            raw = self._writer.register_channel(
                topic=key, message_encoding=_message_encoding(encoding), schema_id=sid,
                metadata={**meta, META_KIND: "raw"},
            )
            js = None
            if known and topic_kind(key) in self.json_topics:
                js = self._writer.register_channel(
                    topic=key + JSON_SUFFIX, message_encoding=JSON_ENCODING, schema_id=sid,
                    metadata={**meta, META_KIND: "json"},
                )
            ids = (raw, js)
            self._channels[(key, encoding)] = ids
        return ids

    def write(self, key: str, encoding: str, payload: bytes, log_time_ns: int) -> bool:
        """Record one received sample (``encoding`` is ``str(sample.encoding)``); False if it
        was not one of ours (counted in ``stats.rejected``)."""
        if self._closed:
            raise RuntimeError("RecordingWriter is closed")
        # Only our payloads are recorded: the right message class for the key, within its
        # size limit. Anything else is counted by reason and left out.
        decoded, reason = limits.check_payload(key, encoding, payload)
        if reason is not None:
            self.stats.rejected[reason] += 1
            if reason == "undecodable":
                self.stats.undecodable += 1
            self.tick()
            return False
        if self._writer is None or self._due_for_split():
            self._open_next()
        assert self._writer is not None
        schema = decoded.SCHEMA if decoded is not None else messages.schema_of_encoding(encoding)
        raw_id, json_id = self._channel_ids(key, encoding, schema)
        publish_time = log_time_ns
        if decoded is not None:
            for name in _WALL_FIELDS:
                value = getattr(decoded, name, None)
                if isinstance(value, int) and value > 0:
                    publish_time = value
                    break
        if isinstance(decoded, (messages.Telemetry, messages.Features)):
            topic = keys.TELEMETRY if isinstance(decoded, messages.Telemetry) else keys.FEATURES
            stream = f"{decoded.robot}/{topic}"
            missing = self._gaps.observe(stream, decoded.t)
            if missing:
                self.stats.missed[topic] += missing
                self._warn_missing(stream, missing, decoded.t)
        self._add(raw_id, log_time_ns, payload, publish_time)
        self.stats.messages += 1
        if json_id is not None and decoded is not None:
            data = json.dumps(decoded.to_json_dict(), allow_nan=False).encode()
            self._add(json_id, log_time_ns, data, publish_time)
            self.stats.json_messages += 1
        if self._view is not None:
            self._write_views(key, schema, decoded, payload, log_time_ns)
        self._unflushed += 1
        self.tick()
        return True

    def _warn_missing(self, stream: str, n: int, t: float) -> None:
        """Say that ``n`` samples are missing before sample time ``t`` (s) of ``stream``, at
        most once per :data:`MISSED_LOG_INTERVAL_S` per stream (a lagging recorder misses many
        in a row)."""
        self._missed_unlogged[stream] += n
        now = time.monotonic()
        if now - self._missed_logged_at.get(stream, -MISSED_LOG_INTERVAL_S) < MISSED_LOG_INTERVAL_S:
            return
        topic = stream.rpartition("/")[2]
        log.warning("%s: %d sample(s) missing from the stream (the latest hole ends at t=%.2f "
                    "s): not received, so not recorded (a router drops for a consumer that "
                    "falls behind; an outage at the source looks the same); missed_%s %d",
                    stream, self._missed_unlogged[stream], t, topic, self.stats.missed[topic])
        self._missed_logged_at[stream] = now
        self._missed_unlogged[stream] = 0

    def _write_views(self, key: str, schema: str | None, decoded: messages.Message | None,
                     payload: bytes, log_time_ns: int) -> None:
        assert self._view is not None
        item: messages.Message | dict | None = decoded
        if foxglove_view.is_status_key(key):
            # Read generically: the status class (issue #10) is not needed for the map.
            try:
                item = decoded.to_dict() if decoded is not None else messages.unpack(payload)
            except PayloadError:
                item = None
        for d in self._view.feed(key, item, log_time_ns):
            self._add(self._derived_channel(d), log_time_ns, d.data, log_time_ns)
            self.stats.foxglove_messages += 1

    def _derived_channel(self, d: foxglove_view.Derived) -> int:
        cid = self._derived.get(d.topic)
        if cid is None:
            assert self._writer is not None
            sid = self._schemas.get(d.schema_name)
            if sid is None:
                sid = self._writer.register_schema(name=d.schema_name,
                                                   encoding=d.schema_encoding,
                                                   data=d.schema_data)
                self._schemas[d.schema_name] = sid
            cid = self._writer.register_channel(
                topic=d.topic, message_encoding=foxglove_view.PROTOBUF, schema_id=sid,
                metadata={META_KIND: FOXGLOVE_KIND})
            self._derived[d.topic] = cid
        return cid

    def _add(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        assert self._writer is not None
        self._seq[channel_id] += 1
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time,
            sequence=self._seq[channel_id],
        )

    def _due_for_split(self) -> bool:
        if self.max_bytes is not None and self._file is not None:
            if self._file.tell() >= self.max_bytes:
                return True
        if self.max_seconds is not None:
            return time.monotonic() - self._opened_at >= self.max_seconds
        return False

    def tick(self) -> None:
        """Close the open chunk if it is older than ``flush_interval_s`` (bounds SIGKILL loss)."""
        if self._writer is None or not self._unflushed:
            return
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self._writer.flush()  # finishes the chunk and flushes the file object
            self.stats.flushed_messages = self.stats.messages
            self._last_flush = now
            self._unflushed = 0
