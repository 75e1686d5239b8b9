"""MCAP layout of hexfault recordings, and the readers/writers built on it.

Layout (one file of a recording):

- one **raw channel** per (key expression, Zenoh encoding): topic = the key, message encoding
  ``msgpack`` (or the encoding's MIME type for non-msgpack payloads), the EXACT bytes received;
  channel metadata ``zenoh_key`` and ``zenoh_encoding`` so replay restores both;
- one **JSON channel** per raw channel whose payload decodes as a known schema: topic
  ``<key>/json``, message encoding ``json``, for Foxglove (which does not decode msgpack);
  NaN becomes null;
- schemas: one per payload schema name (``hexfault/decision/v1``...), encoding ``jsonschema``,
  data = the packaged JSON Schema; shared by the raw and JSON channels;
- ``log_time`` = receive time (wall clock, ns); ``publish_time`` = the payload's own wall-clock
  stamp when it has one (``t_decided_ns``, ``t_ingest_ns``, ``t_ns``), else ``log_time``;
- chunked, zstd-compressed; a chunk is closed at least every ``flush_interval_s`` so a killed
  recorder loses at most that much.

:func:`iter_file` streams every message of every *complete* chunk, also from a file whose
writer was killed (no footer): it is what ``recover``, ``info`` and ``replay`` read with.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

from hexfault import keys, messages
from hexfault.errors import DataFormatError, PayloadError
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

log = logging.getLogger("hexfault.recorder")

JSON_SUFFIX = "/json"
JSON_ENCODING = "json"
MSGPACK_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
META_KEY = "zenoh_key"
META_ENCODING = "zenoh_encoding"
META_KIND = "hexfault_kind"  # "raw" or "json"
PROFILE = ""  # no MCAP well-known profile fits msgpack; readers use the channel metadata
LIBRARY = "hexfault-recorder"
DEFAULT_CHUNK_SIZE = 256 * 1024  # bytes; the time-based flush bounds loss at low rates
JSON_TOPICS_DEFAULT: tuple[str, ...] = (
    keys.FAULT, keys.HEALTH_SEGMENT, keys.FEATURES, keys.TRUTH, keys.TELEMETRY,
)
_WALL_FIELDS = ("t_decided_ns", "t_ingest_ns", "t_ns")


def topic_kind(key: str) -> str | None:
    """The topic name of a hexfault key (``telemetry``, ``fault``..., ``health``), or None."""
    robot_key = keys.parse_robot_key(key)
    if robot_key is not None:
        return robot_key[1]
    svc = keys.parse_service_key(key)
    return svc[0] if svc is not None else None


def _message_encoding(zenoh_encoding: str) -> str:
    mime = zenoh_encoding.partition(";")[0]
    return MSGPACK_ENCODING if mime == messages.MSGPACK else (mime or "application/octet-stream")


@dataclass
class WriterStats:
    """Counts of one recording (all files)."""

    messages: int = 0
    json_messages: int = 0
    undecodable: int = 0
    files: list[Path] = field(default_factory=list)


class RecordingWriter:
    """Write received Zenoh samples into a series of MCAP files under ``out_dir``.

    Not thread-safe: one writer thread owns it. Files are named
    ``<prefix>-<UTC start YYYYmmddTHHMMSSZ>-<index:04d>.mcap`` and split when one exceeds
    ``max_bytes`` or ``max_seconds`` (None: no limit). ``close()`` finishes the current file
    (footer, summary) and is idempotent.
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

    def write(self, key: str, encoding: str, payload: bytes, log_time_ns: int) -> None:
        """Record one received sample (``encoding`` is ``str(sample.encoding)``)."""
        if self._closed:
            raise RuntimeError("RecordingWriter is closed")
        if self._writer is None or self._due_for_split():
            self._open_next()
        assert self._writer is not None
        schema = messages.schema_of_encoding(encoding)
        raw_id, json_id = self._channel_ids(key, encoding, schema)
        decoded: messages.Message | None = None
        if schema in messages.SCHEMAS:
            try:
                decoded = messages.SCHEMAS[schema].from_bytes(payload)
            except PayloadError:
                self.stats.undecodable += 1
        publish_time = log_time_ns
        if decoded is not None:
            for name in _WALL_FIELDS:
                value = getattr(decoded, name, None)
                if isinstance(value, int) and value > 0:
                    publish_time = value
                    break
        self._add(raw_id, log_time_ns, payload, publish_time)
        self.stats.messages += 1
        if json_id is not None and decoded is not None:
            data = json.dumps(decoded.to_json_dict(), allow_nan=False).encode()
            self._add(json_id, log_time_ns, data, publish_time)
            self.stats.json_messages += 1
        self._unflushed += 1
        self.tick()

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
            self._last_flush = now
            self._unflushed = 0


# -- reading ---------------------------------------------------------------------------------
@dataclass
class StreamResult:
    """What :func:`iter_file` found once exhausted."""

    complete_chunks: int = 0
    messages: int = 0
    finished: bool = False  # a footer was read: the writer finished the file
    error: str | None = None  # why reading stopped early (truncated file...)
    bytes_read: int = 0


def iter_file(
    path: str | Path, result: StreamResult | None = None
) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
    """Yield ``(schema, channel, message)`` for every message in every complete chunk, in file
    order, stopping quietly at the first incomplete or corrupt record (recorded in ``result``).
    """
    result = result if result is not None else StreamResult()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        records = reader.records
        while True:
            try:
                record = next(records)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(
                    record, Chunk) else [record]
            except StopIteration:
                break
            except (McapError, ValueError, EOFError, OSError, KeyError) as exc:
                # zstd/CRC/short-read errors: the writer died mid-record. Everything before it
                # was yielded already.
                result.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                break
            except Exception as exc:  # noqa: BLE001 - zstandard.ZstdError and friends
                result.error = f"{type(exc).__name__}: {exc}"
                break
            if isinstance(record, Chunk):
                result.complete_chunks += 1
            for r in inner:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, McapMessage):
                    channel = channels.get(r.channel_id)
                    if channel is None:
                        continue  # its channel was in a lost chunk: cannot be interpreted
                    result.messages += 1
                    yield schemas.get(channel.schema_id), channel, r
            if isinstance(record, DataEnd):
                result.finished = True
            if isinstance(record, Footer):
                result.finished = True
                break
        result.bytes_read = f.tell()


def iter_files(
    paths: list[str | Path],
) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
    """:func:`iter_file` over several files (a split recording) in the given order."""
    for p in paths:
        yield from iter_file(p)


@dataclass
class RecoverReport:
    """Counts from :func:`recover`."""

    complete_chunks: int
    messages: int
    channels: int
    finished: bool
    error: str | None

    def summary(self) -> str:
        state = "input was finished properly" if self.finished else "input had no footer"
        tail = f"; stopped at: {self.error}" if self.error else ""
        return (f"recovered {self.messages} messages on {self.channels} channels from "
                f"{self.complete_chunks} complete chunks ({state}{tail})")


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Rewrite every complete chunk of ``src`` (e.g. a killed recorder's file) into ``dst``."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise DataFormatError(f"no such file: {src}")
    if src.resolve() == dst.resolve():
        raise DataFormatError("recover needs a different output file")
    if not _has_magic(src):
        raise DataFormatError(f"{src} is not an MCAP file (bad magic)")
    result = StreamResult()
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    with open(dst, "wb") as out:
        writer = Writer(out, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=LIBRARY)
        try:
            for schema, channel, msg in iter_file(src, result):
                if channel.id not in channel_map:
                    sid = 0
                    if schema is not None:
                        if schema.id not in schema_map:
                            schema_map[schema.id] = writer.register_schema(
                                schema.name, schema.encoding, schema.data)
                        sid = schema_map[schema.id]
                    channel_map[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, sid, dict(channel.metadata))
                writer.add_message(channel_map[channel.id], msg.log_time, msg.data,
                                   msg.publish_time, msg.sequence)
        finally:
            writer.finish()
    return RecoverReport(result.complete_chunks, result.messages, len(channel_map),
                         result.finished, result.error)


def _has_magic(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89MCAP0\r\n"


@dataclass
class ChannelInfo:
    """One channel's summary in :func:`info`."""

    topic: str
    message_encoding: str
    schema: str
    messages: int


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

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["channels"] = [c.__dict__ for c in self.channels]
        return d


def info(path: str | Path) -> FileInfo:
    """Channels, message counts and time range; uses the summary when the file has one,
    otherwise streams the complete chunks of an unfinished file."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"no such file: {path}")
    if not _has_magic(path):
        raise DataFormatError(f"{path} is not an MCAP file (bad magic)")
    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f).get_summary()
    except Exception:  # noqa: BLE001 - no footer / truncated: fall back to streaming
        summary = None
    if summary is not None and summary.statistics is not None:
        st = summary.statistics
        chans = [
            ChannelInfo(c.topic, c.message_encoding,
                        summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                        st.channel_message_counts.get(cid, 0))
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
    chans = [ChannelInfo(c.topic, c.message_encoding, s.name if s else "", counts[cid])
             for cid, (c, s) in sorted(seen.items())]
    return FileInfo(str(path), result.finished, result.messages, start, end,
                    result.complete_chunks, chans, result.error)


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
    if fi.error:
        lines.append(f"stopped:   {fi.error}")
    lines.append(f"channels:  {len(fi.channels)}")
    width = max([len(c.topic) for c in fi.channels] + [5])
    for c in fi.channels:
        lines.append(f"  {c.topic:<{width}}  {c.messages:>9}  {c.message_encoding:<8} {c.schema}")
    return "\n".join(lines)
