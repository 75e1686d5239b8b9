"""Repair of damaged or unfinished recordings: ``hexfault mcap recover``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from hexfault.errors import DataFormatError
from hexfault.runtime.recording import (
    DEFAULT_CHUNK_SIZE,
    LIBRARY,
    PROFILE,
    StreamResult,
    check_mcap,
    iter_file,
)


@dataclass
class RecoverReport:
    """Counts from :func:`recover`."""

    complete_chunks: int
    messages: int
    channels: int
    finished: bool  # the input had a valid footer
    error: str | None
    damaged_chunks: int = 0
    skipped_bytes: int = 0
    orphaned_messages: int = 0
    truncated: bool = False

    def summary(self) -> str:
        footer = "input had a footer" if self.finished else "input had no footer"
        lost = []
        if self.damaged_chunks:
            lost.append(f"{self.damaged_chunks} damaged chunk(s) skipped")
        if self.skipped_bytes:
            lost.append(f"{self.skipped_bytes} byte(s) skipped")
        if self.orphaned_messages:
            lost.append(f"{self.orphaned_messages} message(s) of lost channels dropped")
        if self.truncated:
            lost.append("truncated last record dropped")
        state = footer + ("; " + ", ".join(lost) if lost else "; nothing damaged")
        tail = f"; first problem: {self.error}" if self.error else ""
        return (f"recovered {self.messages} messages on {self.channels} channels from "
                f"{self.complete_chunks} complete chunks ({state}{tail})")


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Rewrite every readable chunk of ``src`` (a killed recorder's file, or one with damaged
    chunks) into a properly finished ``dst``; damaged chunks are skipped and counted."""
    src, dst = Path(src), Path(dst)
    check_mcap(src)
    if dst.exists() and src.resolve() == dst.resolve():
        raise DataFormatError("recover needs a different output file")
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
                         result.finished, result.error, result.damaged_chunks,
                         result.skipped_bytes, result.orphaned_messages, result.truncated)
