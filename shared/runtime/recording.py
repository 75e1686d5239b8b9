"""MCAP layout of hexfault recordings and the reader every tool shares.

Layout (one file of a recording):

- one **raw channel** per (key expression, Zenoh encoding): topic = the key, message encoding
  ``msgpack`` (or the encoding's MIME type for non-msgpack payloads), the EXACT bytes received;
  channel metadata ``zenoh_key`` and ``zenoh_encoding`` so replay restores both;
- one **JSON channel** per raw channel whose payload decodes as a known schema: topic
  ``<key>/json``, message encoding ``json``, for Foxglove (which does not decode msgpack):
  the exact mirror of the msgpack map (payloads carry no NaN or null);
- the **Foxglove views** (``hexfault_kind`` ``foxglove``): ``hexfault/scene``
  (``foxglove.SceneUpdate``) and ``hexfault/log`` (``foxglove.Log``), protobuf with
  foxglove-sdk's schemas (:mod:`hexfault.runtime.foxglove_view`); not replayed;
- schemas: one per payload schema name (``hexfault/decision/v2``...), encoding ``jsonschema``,
  data = the packaged JSON Schema; shared by the raw and JSON channels;
- ``log_time`` = receive time (wall clock, ns); ``publish_time`` = the payload's own wall-clock
  stamp when it has one (``t_decided_ns``, ``t_ingest_ns``, ``t_ns``), else ``log_time``;
- chunked, zstd-compressed; a chunk is closed at least every ``flush_interval_s`` so a killed
  recorder loses at most that much.

:func:`iter_file` streams every message of every *complete* chunk, also from a file whose
writer was killed (no footer): it is what ``hexfault eval``, ``replay``, ``mcap info`` and
``mcap recover`` read with. The writer (:mod:`hexfault.recorder.writer`) and the repair
(:mod:`hexfault.recorder.repair`) live in the recorder.
"""

from __future__ import annotations

import io
import logging
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

from hexfault.errors import DataFormatError
from hexfault.runtime import keys

log = logging.getLogger("hexfault.recording")

JSON_SUFFIX = "/json"
JSON_ENCODING = "json"
MSGPACK_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
META_KEY = "zenoh_key"
META_ENCODING = "zenoh_encoding"
META_KIND = "hexfault_kind"  # "raw", "json" or "foxglove"
PROFILE = ""  # no MCAP well-known profile fits msgpack; readers use the channel metadata
LIBRARY = "hexfault-recorder"
DEFAULT_CHUNK_SIZE = 256 * 1024  # bytes; the time-based flush bounds loss at low rates
#: Topics whose samples get a JSON copy (recorder) or a JSON channel (``hexfault foxglove``).
JSON_TOPICS_DEFAULT: tuple[str, ...] = (
    keys.FAULT, keys.HEALTH_SEGMENT, keys.FEATURES, keys.TRUTH, keys.TELEMETRY,
    "status",  # hexfault/<robot>/status (issue #10): copied once its schema is a known one
)


def topic_kind(key: str) -> str | None:
    """The topic name of a hexfault key (``telemetry``, ``fault``..., ``health``), or None."""
    robot_key = keys.parse_robot_key(key)
    if robot_key is not None:
        return robot_key[1]
    svc = keys.parse_service_key(key)
    return svc[0] if svc is not None else None


# -- reading ---------------------------------------------------------------------------------
MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = 9  # opcode (1 byte) + body length (uint64 LE)
_FOOTER_RECORD = _RECORD_HEADER + 20  # Footer body: summary_start, summary_offset_start, crc
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4  # start/end time, uncompressed size, crc, compression length
_COMPRESSIONS = ("", "zstd", "lz4")
#: A chunk claiming more than this uncompressed is treated as damaged, bytes (our writer closes
#: chunks at ``DEFAULT_CHUNK_SIZE``; this only stops a flipped size field allocating gigabytes).
MAX_CHUNK_UNCOMPRESSED = 1 << 30
#: Top-level record types our writer produces (data and summary sections). Anything else at a
#: record boundary is damage, not a future extension: the files are ours.
_TOP_LEVEL = {int(o) for o in Opcode}
_SUMMARY_READERS: dict[int, Any] = {int(Opcode.SCHEMA): Schema.read,
                                    int(Opcode.CHANNEL): Channel.read}


def _losses(damaged_chunks: int, skipped_bytes: int, orphaned_messages: int) -> list[str]:
    """The words for what damage took, in the order every report gives them."""
    parts = []
    if damaged_chunks:
        parts.append(f"{damaged_chunks} damaged chunk(s)")
    if skipped_bytes:
        parts.append(f"{skipped_bytes} byte(s) skipped")
    if orphaned_messages:
        parts.append(f"{orphaned_messages} message(s) of lost channels")
    return parts


@dataclass
class StreamResult:
    """What :func:`iter_file` found once exhausted.

    ``complete_chunks`` chunks were read; ``damaged_chunks`` chunk records (recognised by
    opcode and a consistent length) failed to decompress or failed their CRC; ``skipped_bytes``
    bytes of the file were not read because of damage (damaged chunks included, up to the next
    readable chunk). ``truncated``: the file ends inside a record (a killed writer; the normal
    state of an unfinished file). ``orphaned_messages``: messages whose channel was defined
    only in a damaged chunk (counted, not yielded). ``errors``: one line per problem, naming the
    byte offset and chunk number; ``error`` is the first of them.
    """

    complete_chunks: int = 0
    messages: int = 0
    finished: bool = False  # a valid footer is at the end of the file: the writer finished it
    error: str | None = None
    bytes_read: int = 0
    damaged_chunks: int = 0
    skipped_bytes: int = 0
    orphaned_messages: int = 0
    truncated: bool = False
    errors: list[str] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        """Data was lost inside the file (not only an unfinished tail)."""
        return bool(self.damaged_chunks or self.skipped_bytes or self.orphaned_messages)

    def _problem(self, text: str) -> None:
        self.errors.append(text)
        if self.error is None:
            self.error = text

    def describe(self) -> str:
        """One-line summary of what could not be read ("" when everything was read)."""
        parts = _losses(self.damaged_chunks, self.skipped_bytes, self.orphaned_messages)
        if self.truncated:
            parts.append("truncated last record (unfinished file)")
        return ", ".join(parts)


@dataclass
class ReadTotals:
    """What could not be read from several recordings: their :class:`StreamResult`\\ s summed
    (``hexfault eval`` and ``hexfault replay`` report it)."""

    files_damaged: int = 0
    files_unfinished: int = 0
    damaged_chunks: int = 0
    skipped_bytes: int = 0
    orphaned_messages: int = 0
    truncated_files: int = 0
    problems: list[str] = field(default_factory=list)

    def add(self, result: StreamResult) -> None:
        """Fold one file's ``StreamResult`` in."""
        self.files_damaged += bool(result.damaged)
        self.files_unfinished += not result.finished
        self.damaged_chunks += result.damaged_chunks
        self.skipped_bytes += result.skipped_bytes
        self.orphaned_messages += result.orphaned_messages
        self.truncated_files += bool(result.truncated)
        self.problems.extend(result.errors)

    @property
    def lost_data(self) -> bool:
        """Something inside a file could not be read (not counting an unfinished tail)."""
        return bool(self.damaged_chunks or self.skipped_bytes or self.orphaned_messages)

    def describe(self) -> str:
        """"" when nothing was lost, else one line of counts."""
        parts = _losses(self.damaged_chunks, self.skipped_bytes, self.orphaned_messages)
        if self.truncated_files:
            parts.append(f"{self.truncated_files} truncated file(s)")
        return ", ".join(parts)

    def describe_unfinished(self) -> str:
        """"" when every file had a footer, else a note (not damage: a killed recorder)."""
        if not self.files_unfinished:
            return ""
        return (f"{self.files_unfinished} file(s) without footer (unfinished recording, read "
                "up to the last complete chunk)")


def check_mcap(path: str | Path) -> Path:
    """Return ``path`` if it is a non-empty file starting with the MCAP magic bytes, else raise
    :class:`DataFormatError` with a message saying what it is instead."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"no such file: {path}")
    size = path.stat().st_size
    if size == 0:
        raise DataFormatError(f"{path}: empty file (0 bytes), not an MCAP recording")
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        raise DataFormatError(f"{path}: not an MCAP file (bad magic bytes {head[:8]!r})")
    return path


def has_footer(path: str | Path) -> bool:
    """Whether ``path`` (an MCAP file, see :func:`check_mcap`) ends with a valid footer; cheap:
    reads only the last bytes."""
    path = check_mcap(path)
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        return _footer_summary_start(mm, len(mm)) is not None


def _exc_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _u64(buf: Any, pos: int) -> int:
    return int(struct.unpack_from("<Q", buf, pos)[0])


def _footer_summary_start(mm: Any, size: int) -> int | None:
    """``summary_start`` of a valid footer at the end of the file, or None (no footer)."""
    at = size - len(MAGIC) - _FOOTER_RECORD
    if at < len(MAGIC) or mm[size - len(MAGIC):size] != MAGIC:
        return None
    if mm[at] != Opcode.FOOTER or _u64(mm, at + 1) != 20:
        return None
    return _u64(mm, at + _RECORD_HEADER)


def _chunk_at(mm: Any, pos: int, end: int) -> Chunk | None:
    """The chunk record at ``pos`` if its header is self-consistent (opcode, record length equal
    to the sum of its fields, known compression, sane sizes), else None. Not decompressed."""
    if end - pos < _RECORD_HEADER + _CHUNK_FIXED + 8 or mm[pos] != Opcode.CHUNK:
        return None
    length = _u64(mm, pos + 1)
    b = pos + _RECORD_HEADER
    if length > end - b or length < _CHUNK_FIXED + 8:
        return None
    start_t, end_t, usize = struct.unpack_from("<QQQ", mm, b)
    crc, clen = struct.unpack_from("<II", mm, b + 24)
    if clen > 8 or usize > MAX_CHUNK_UNCOMPRESSED or start_t > end_t:
        return None
    c0 = b + _CHUNK_FIXED
    try:
        compression = bytes(mm[c0:c0 + clen]).decode("ascii")
    except UnicodeDecodeError:
        return None
    if compression not in _COMPRESSIONS:
        return None
    d0 = c0 + clen + 8
    if d0 > b + length or _u64(mm, c0 + clen) != b + length - d0:
        return None
    return Chunk(compression=compression, data=bytes(mm[d0:b + length]),
                 message_end_time=end_t, message_start_time=start_t,
                 uncompressed_crc=crc, uncompressed_size=usize)


def _next_chunk(mm: Any, pos: int, end: int, search_end: int | None = None) -> int | None:
    """Offset of the next self-consistent chunk record (ending by ``end``) that starts at or
    after ``pos`` and before ``search_end`` (default ``end``), or None."""
    op = bytes([int(Opcode.CHUNK)])
    stop = end if search_end is None else min(search_end, end)
    while True:
        pos = mm.find(op, pos, stop)
        if pos < 0:
            return None
        if _chunk_at(mm, pos, end) is not None:
            return pos
        pos += 1


def _plausible(mm: Any, op: int, pos: int, body: int, length: int) -> bool:
    """Whether a non-chunk record's length fits its type (catches a flipped opcode byte that
    would otherwise skip a whole chunk as some other record)."""
    if op == Opcode.HEADER:
        return pos == len(MAGIC)
    if op == Opcode.DATA_END:
        return length == 4
    if op == Opcode.FOOTER:
        return length == 20
    if op == Opcode.MESSAGE_INDEX:  # channel id u16, then u32-prefixed (u64, u64) pairs
        return (length >= 6 and int(struct.unpack_from("<I", mm, body + 2)[0]) == length - 6
                and (length - 6) % 16 == 0)
    return True


def _summary_records(mm: Any, start: int, end: int) -> Iterator[Schema | Channel]:
    """Schemas and channels of the summary section ``[start, end)`` (best effort)."""
    pos = start
    while pos + _RECORD_HEADER <= end:
        op, length = mm[pos], _u64(mm, pos + 1)
        b = pos + _RECORD_HEADER
        if length > end - b:
            return
        reader = _SUMMARY_READERS.get(op)
        if reader is not None:
            try:
                yield reader(ReadDataStream(io.BytesIO(mm[b:b + length])))
            except Exception:  # noqa: BLE001 - a damaged summary only loses this shortcut
                return
        pos = b + length


def _take(
    r: object, schemas: dict[int, Schema], channels: dict[int, Channel], result: StreamResult
) -> tuple[Schema | None, Channel, McapMessage] | None:
    """Register a schema or channel record; for a message, ``(schema, channel, message)``, or
    None (and counted) when its channel was never seen."""
    if isinstance(r, Schema):
        schemas[r.id] = r
    elif isinstance(r, Channel):
        channels[r.id] = r
    elif isinstance(r, McapMessage):
        channel = channels.get(r.channel_id)
        if channel is None:
            result.orphaned_messages += 1
            return None
        result.messages += 1
        return schemas.get(channel.schema_id), channel, r
    return None


def iter_file(
    path: str | Path, result: StreamResult | None = None
) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
    """Yield ``(schema, channel, message)`` for every message of every readable chunk, in file
    order; never raises on damage inside the file.

    Raises :class:`DataFormatError` (on the first ``next``) when ``path`` is missing, empty or
    not MCAP. A damaged chunk (bad zstd data, CRC mismatch, impossible length) is counted and
    reading resynchronises on the next self-consistent chunk record, so every undamaged chunk
    after it is still read; a record cut off by the end of the file (killed writer) ends the
    file. Every problem is logged as a warning naming the file, byte offset and chunk number,
    and counted in ``result`` (see :class:`StreamResult`). When the file has a footer, the
    schemas and channels of its summary are known from the start, so messages in an intact
    chunk are not lost because their channel was declared in a damaged one.
    """
    result = result if result is not None else StreamResult()
    path = check_mcap(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        size = len(mm)
        summary_start = _footer_summary_start(mm, size)
        result.finished = summary_start is not None
        data_end = size
        if summary_start is not None and len(MAGIC) < summary_start <= size:
            for r in _summary_records(mm, summary_start, size - len(MAGIC) - _FOOTER_RECORD):
                (schemas if isinstance(r, Schema) else channels)[r.id] = r  # type: ignore[index]
        chunk_no = 0  # chunk records met so far (read or damaged), for the messages

        def problem(at: int, what: str, resume: int | None) -> None:
            skipped = (resume if resume is not None else data_end) - at
            tail = (f"skipped {skipped} bytes to the next chunk at byte {resume}"
                    if resume is not None else f"nothing readable in the last {skipped} bytes")
            text = f"{path}: at byte {at} (chunk {chunk_no}): {what}; {tail}"
            result._problem(text)
            log.warning("%s", text)

        pos = len(MAGIC)
        while pos < data_end:
            if data_end - pos < _RECORD_HEADER:
                result.truncated = True
                problem(pos, "file ends inside a record header", None)
                break
            op, length = mm[pos], _u64(mm, pos + 1)
            body = pos + _RECORD_HEADER
            if op == Opcode.CHUNK:
                chunk = _chunk_at(mm, pos, data_end)
                if chunk is not None:
                    chunk_no += 1
                    try:
                        inner = breakup_chunk(chunk, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - zstd, CRC, short reads: any is damage
                        result.damaged_chunks += 1
                        nxt = _next_chunk(mm, body + length, data_end)
                        problem(pos, f"damaged chunk: {_exc_text(exc)}", nxt)
                        result.skipped_bytes += (nxt if nxt is not None else data_end) - pos
                        if nxt is None:
                            break
                        pos = nxt
                        continue
                    result.complete_chunks += 1
                    for r in inner:
                        item = _take(r, schemas, channels, result)
                        if item is not None:
                            yield item
                    pos = body + length
                    continue
            if (op == Opcode.CHUNK or op not in _TOP_LEVEL or length > data_end - body
                    or not _plausible(mm, op, pos, body, length)):
                nxt = _next_chunk(mm, pos + 1, data_end)
                if nxt is None and not result.finished and length > data_end - body and (
                        op in _TOP_LEVEL):
                    # A record cut off by the end of the file: what a killed writer leaves.
                    result.truncated = True
                    problem(pos, f"file ends inside record opcode 0x{op:02x} "
                            f"({length} bytes announced, {data_end - body} present)", None)
                    break
                if op == Opcode.CHUNK:
                    chunk_no += 1
                    result.damaged_chunks += 1
                what = (f"damaged chunk header (length {length})" if op == Opcode.CHUNK
                        else f"unreadable record (opcode 0x{op:02x}, length {length})")
                problem(pos, what, nxt)
                result.skipped_bytes += (nxt if nxt is not None else data_end) - pos
                if nxt is None:
                    break
                pos = nxt
                continue
            if op in (Opcode.DATA_END, Opcode.FOOTER):
                break  # messages live only in the data section; the summary was read above
            # A damaged length can make a record swallow the chunks after it: a whole,
            # self-consistent chunk header inside a record body means the length is a lie.
            hidden = _next_chunk(mm, body, data_end, search_end=body + length)
            if hidden is not None:
                problem(pos, f"record opcode 0x{op:02x} claims {length} bytes, covering the "
                        f"chunk at byte {hidden}", hidden)
                result.skipped_bytes += hidden - pos
                pos = hidden
                continue
            if op in _SUMMARY_READERS or op == Opcode.MESSAGE:
                # Top-level definitions or unchunked messages (other writers than ours).
                try:
                    stream = ReadDataStream(io.BytesIO(mm[body:body + length]))
                    r = (McapMessage.read(stream, length) if op == Opcode.MESSAGE
                         else _SUMMARY_READERS[op](stream))
                except Exception as exc:  # noqa: BLE001 - a damaged record is counted
                    problem(pos, f"unreadable record opcode 0x{op:02x}: {_exc_text(exc)}",
                            body + length)
                    result.skipped_bytes += 9 + length
                else:
                    item = _take(r, schemas, channels, result)
                    if item is not None:
                        yield item
            pos = body + length
        result.bytes_read = min(pos, size)
        if not result.finished and not result.truncated:
            # Ends on a record boundary without a footer: a writer killed between chunks.
            log.warning("%s: no footer (unfinished recording); read its %d complete chunk(s)",
                        path, result.complete_chunks)


def iter_files(
    paths: list[str | Path], results: list[StreamResult] | None = None,
) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
    """:func:`iter_file` over several files (a split recording) in the given order; one
    :class:`StreamResult` per file is appended to ``results`` when given."""
    for p in paths:
        result = StreamResult()
        if results is not None:
            results.append(result)
        yield from iter_file(p, result)
