"""Settings of the recorder and of ``hexfault replay``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from hexfault.errors import ConfigError
from hexfault.recorder import writer
from hexfault.runtime import keys, recording, zconf


@dataclass
class RecorderConfig:
    """Recorder settings.

    Attributes:
        out_dir: directory of the MCAP files.
        key: key expression to record (default ``hexfault/**``).
        prefix: file name prefix.
        max_bytes: start a new file once one reaches this size, bytes (None: never).
        max_seconds: start a new file after this long, s (None: never).
        chunk_size: MCAP chunk size, bytes.
        flush_interval_s: close the open chunk at least this often, s (bounds SIGKILL loss).
        json_topics: topics that also get a JSON copy channel (``fault``, ``health``...).
        queue_size: bound of the receive queue, samples.
        name: instance name (health key ``hexfault/health/recorder/<name>``).
        expect_within_s: log an ERROR when nothing but our own health arrives for this long, s.
        health_period_s: health period, s.
        zenoh: Zenoh connection settings.
        recover: with ``key`` ``hexfault/**``, receive decisions (``hexfault/*/fault``) through
            a recovering subscriber (:mod:`hexfault.runtime.recovery`): what a partition made
            it miss is fetched from stage 1's cache when the link heals.
        recover_history: decisions per robot fetched when a publisher is (re)discovered.
        foxglove: also write the Foxglove views (:mod:`hexfault.runtime.foxglove_view`).
    """

    out_dir: Path
    key: str = keys.ALL
    prefix: str = "hexfault"
    max_bytes: int | None = None
    max_seconds: float | None = None
    chunk_size: int = recording.DEFAULT_CHUNK_SIZE
    flush_interval_s: float = 1.0
    json_topics: tuple[str, ...] = writer.JSON_TOPICS_DEFAULT
    queue_size: int = 100_000
    name: str = "recorder"
    expect_within_s: float = 10.0
    health_period_s: float = 1.0
    zenoh: zconf.ZenohOptions = field(default_factory=zconf.ZenohOptions)
    recover: bool = True
    recover_history: int = 600
    foxglove: bool = True

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an impossible setting."""
        if self.max_bytes is not None and self.max_bytes < 1024:
            raise ConfigError("--max-bytes must be at least 1024")
        if self.max_seconds is not None and self.max_seconds <= 0:
            raise ConfigError("--max-seconds must be > 0")
        if self.chunk_size < 1024:
            raise ConfigError("--chunk-size must be at least 1024")
        if self.flush_interval_s <= 0 or self.queue_size < 1 or self.expect_within_s <= 0:
            raise ConfigError("--flush-interval, --queue-size and --expect-within must be > 0")
        unknown = set(self.json_topics) - set(writer.JSON_TOPICS_DEFAULT)
        if unknown:
            raise ConfigError(f"unknown --json-topics {sorted(unknown)}; choose from "
                              f"{', '.join(writer.JSON_TOPICS_DEFAULT)}")
        keys.validate_name(self.name, "recorder name")
        try:
            zenoh.KeyExpr(self.key)
        except Exception as exc:  # zenoh.ZError: not a canonical key expression
            raise ConfigError(f"invalid --key {self.key!r}: {exc}") from exc


REPLAY_TOPICS: tuple[str, ...] = (
    keys.TELEMETRY, keys.FEATURES, keys.FAULT, keys.TRUTH, keys.HEALTH_SEGMENT, keys.STATUS,
)


@dataclass
class ReplayConfig:
    """Replay settings.

    Attributes:
        paths: MCAP files, replayed in order.
        rate: speed multiplier of the original timing (2.0 = twice as fast).
        fast: no timing at all, as fast as possible.
        robots: only these robots (None: all).
        topics: only these topics (default ``telemetry``).
        loop: start again at the end until stopped.
        wait_matching_s: at most this long in total, wait for a subscriber to match each new
            key before its first put, s (so the first samples are not lost to a cold route).
        progress: show a progress bar.
        skip_damaged: exit 0 even when damaged chunks had to be skipped (still warned/counted).
        zenoh: Zenoh connection settings.
    """

    paths: list[Path]
    rate: float = 1.0
    fast: bool = False
    robots: list[str] | None = None
    topics: list[str] = field(default_factory=lambda: [keys.TELEMETRY])
    loop: bool = False
    wait_matching_s: float = 1.0
    progress: bool = True
    skip_damaged: bool = False
    zenoh: zconf.ZenohOptions = field(default_factory=zconf.ZenohOptions)

    def validate(self) -> None:
        """Raise :class:`ConfigError`/:class:`DataFormatError` on bad settings or files."""
        if not self.paths:
            raise ConfigError("give at least one MCAP file")
        for p in self.paths:
            recording.check_mcap(p)  # missing / empty / not MCAP: DataFormatError before any put
        if self.rate <= 0:
            raise ConfigError("--rate must be > 0")
        bad = set(self.topics) - set(REPLAY_TOPICS)
        if bad:
            raise ConfigError(f"unknown --topic {sorted(bad)}; choose from {REPLAY_TOPICS}")
        for r in self.robots or []:
            keys.validate_robot_id(r)
