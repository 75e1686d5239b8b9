"""``hexfault replay``: publish recorded payloads back into Zenoh.

Reads the raw channels of one or more MCAP files (a split recording in order; unfinished files
are read up to their last complete chunk), and puts each message's exact bytes on its original
key with its original Zenoh encoding. Timing: the original gaps between receive times
(``log_time``) by default, divided by ``--rate``, or none with ``--fast``. JSON copy channels
are never replayed.

Bad input is never silent. A missing, empty or non-MCAP file is an error before anything is
published (exit 2). A damaged chunk inside a file is skipped with a warning naming the file,
byte offset and chunk, and the chunks after it are still replayed; the final line counts what
was skipped, and the exit code is 1 (data was lost) unless ``--skip-damaged`` says that is
acceptable. A file that simply ends inside its last record (a recorder killed without a footer)
is replayed up to its last complete chunk with a warning and exit 0: that is the documented
state of an unfinished recording. If no message at all could be read, the exit code is 2.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from hexfault import keys, zconf
from hexfault.errors import ConfigError, DataFormatError
from hexfault.progress import Progress
from hexfault.recorder import mcapio
from hexfault.service import install_signal_handlers

log = logging.getLogger("hexfault.replay")

REPLAY_TOPICS: tuple[str, ...] = (
    keys.TELEMETRY, keys.FEATURES, keys.FAULT, keys.TRUTH, keys.HEALTH_SEGMENT,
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
    zenoh: zconf.ZenohSettings = field(default_factory=zconf.ZenohSettings)

    def validate(self) -> None:
        """Raise :class:`ConfigError`/:class:`DataFormatError` on bad settings or files."""
        if not self.paths:
            raise ConfigError("give at least one MCAP file")
        for p in self.paths:
            mcapio.check_mcap(p)  # missing / empty / not MCAP: DataFormatError before any put
        if self.rate <= 0:
            raise ConfigError("--rate must be > 0")
        bad = set(self.topics) - set(REPLAY_TOPICS)
        if bad:
            raise ConfigError(f"unknown --topic {sorted(bad)}; choose from {REPLAY_TOPICS}")
        for r in self.robots or []:
            keys.validate_robot_id(r)


def _selected(channel_topic: str, meta: dict[str, str], cfg: ReplayConfig) -> bool:
    if meta.get(mcapio.META_KIND) == "json" or channel_topic.endswith(mcapio.JSON_SUFFIX):
        return False
    key = meta.get(mcapio.META_KEY, channel_topic)
    kind = mcapio.topic_kind(key)
    if kind not in cfg.topics:
        return False
    if cfg.robots:
        rk = keys.parse_robot_key(key)
        return rk is not None and rk[0] in cfg.robots
    return True


def _count(paths: Sequence[Path], cfg: ReplayConfig) -> int:
    """Messages that will be replayed per pass, from the summaries (0 if a file has none)."""
    total = 0
    for p in paths:
        if not mcapio.has_footer(p):
            return 0  # would need a full read (and its warnings) just for the progress bar
        fi = mcapio.info(p)
        total += sum(c.messages for c in fi.channels if _selected(c.topic, {}, cfg))
    return total


@dataclass
class ReplayStats:
    """Counts of one replay (the read counts are of the first pass over the files)."""

    sent: int = 0
    read: int = 0
    files: int = 0
    damaged_files: int = 0
    damaged_chunks: int = 0
    skipped_bytes: int = 0
    orphaned_messages: int = 0
    truncated_files: int = 0

    @property
    def lost_data(self) -> bool:
        """Something inside a file could not be read (not counting an unfinished tail)."""
        return bool(self.damaged_chunks or self.skipped_bytes or self.orphaned_messages)

    def add(self, result: mcapio.StreamResult) -> None:
        """Fold one file's read result in."""
        self.files += 1
        self.read += result.messages
        self.damaged_files += result.damaged
        self.damaged_chunks += result.damaged_chunks
        self.skipped_bytes += result.skipped_bytes
        self.orphaned_messages += result.orphaned_messages
        self.truncated_files += result.truncated

    def line(self, seconds: float) -> str:
        """The final report line."""
        return (f"replayed {self.sent} messages in {seconds:.2f} s from {self.files} file(s) "
                f"({self.read} messages read); skipped {self.damaged_chunks} damaged chunk(s) "
                f"({self.skipped_bytes} bytes) in {self.damaged_files} file(s), "
                f"{self.orphaned_messages} message(s) of lost channels, "
                f"{self.truncated_files} truncated file(s)")


def replay(cfg: ReplayConfig, session: zenoh.Session, stop: threading.Event,
           stats: ReplayStats | None = None) -> int:
    """Replay into an open ``session`` until done or ``stop`` is set; returns messages put.
    Read/damage counts of the first pass go into ``stats``."""
    stats = stats if stats is not None else ReplayStats()
    publishers: dict[str, zenoh.Publisher] = {}
    first_pass = True
    matching_budget = cfg.wait_matching_s
    sent = 0
    total = _count(cfg.paths, cfg) if cfg.progress else 0
    try:
        while not stop.is_set():
            pass_start_wall: float | None = None
            first_log: int | None = None
            results: list[mcapio.StreamResult] = []
            with Progress(total, "replay", enabled=cfg.progress and total > 0) as bar:
                for _schema, channel, msg in mcapio.iter_files(list(cfg.paths), results):
                    if stop.is_set():
                        break
                    meta = dict(channel.metadata)
                    if not _selected(channel.topic, meta, cfg):
                        continue
                    key = meta.get(mcapio.META_KEY, channel.topic)
                    encoding = meta.get(mcapio.META_ENCODING) or "zenoh/bytes"
                    if not cfg.fast:
                        if first_log is None:
                            first_log, pass_start_wall = msg.log_time, time.monotonic()
                        assert pass_start_wall is not None
                        due = pass_start_wall + (msg.log_time - first_log) / 1e9 / cfg.rate
                        delay = due - time.monotonic()
                        if delay > 0 and stop.wait(delay):
                            break
                    pub = publishers.get(key)
                    if pub is None:
                        # BLOCK: --fast must not lose samples to a full transmit queue
                        # (put's default congestion control is DROP).
                        pub = session.declare_publisher(
                            key, congestion_control=zenoh.CongestionControl.BLOCK
                        )
                        publishers[key] = pub
                        spent = _wait_matching(pub, matching_budget, stop)
                        matching_budget -= spent
                        if pass_start_wall is not None:
                            # Waiting is not part of the recording: shift the time base so
                            # the gaps after it keep their original length.
                            pass_start_wall += spent
                    pub.put(msg.data, encoding=zenoh.Encoding(encoding))
                    sent += 1
                    stats.sent = sent
                    bar.update(1)
            if first_pass:
                for r in results:
                    stats.add(r)
                first_pass = False
            if not cfg.loop:
                break
    finally:
        for pub in publishers.values():
            pub.undeclare()
    return sent


def _wait_matching(pub: zenoh.Publisher, budget_s: float, stop: threading.Event) -> float:
    """Wait up to ``budget_s`` for ``pub`` to have a subscriber; return the seconds spent."""
    start = time.monotonic()
    while time.monotonic() - start < budget_s and not stop.is_set():
        if pub.matching_status.matching:
            break
        time.sleep(0.01)
    return time.monotonic() - start


def main(config: ReplayConfig) -> int:
    """Run a replay; SIGINT/SIGTERM stop it cleanly (exit 0).

    Exit codes: 0 all read data replayed (an unfinished file's cut-off last record does not
    count as damage); 1 damaged chunks were skipped (unless ``skip_damaged``); 2 bad files
    (raised as :class:`DataFormatError`) or nothing readable at all.
    """
    config.validate()
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        install_signal_handlers(stop)
    with zconf.open_session(config.zenoh.build()) as session:
        t0 = time.monotonic()
        stats = ReplayStats()
        replay(config, session, stop, stats)
        # Let the last puts leave the process before the session closes.
        time.sleep(0.2)
    line = stats.line(time.monotonic() - t0)
    if stats.read == 0 and not stop.is_set():
        # Every file was read to its end (not stopped by a signal) and gave nothing.
        raise DataFormatError(f"no readable message in {len(config.paths)} file(s): {line}")
    if stats.lost_data:
        log.warning("%s", line)
        if not config.skip_damaged:
            log.error("data was lost to damaged chunks (exit 1; --skip-damaged accepts that)")
            return 1
        return 0
    log.info("%s", line)
    return 0


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The replay flags (``hexfault replay``)."""
    if parser is None:
        parser = argparse.ArgumentParser(prog="hexfault replay")
    parser.description = (
        "Publish recorded hexfault payloads (exact bytes, original keys and encodings) back "
        "into Zenoh, with the original timing, --rate N times faster, or --fast."
    )
    parser.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap",
                        help="recording(s), replayed in the order given")
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, metavar="N",
                       help="speed multiplier of the original timing (default 1)")
    speed.add_argument("--fast", action="store_true", help="as fast as possible")
    parser.add_argument("--robot", action="append", default=None, metavar="ID",
                        help="only this robot (repeatable; default all)")
    parser.add_argument("--topic", action="append", default=None, choices=REPLAY_TOPICS,
                        help="only this topic (repeatable; default telemetry)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--wait-matching", type=float, default=1.0, metavar="S",
                        help="wait at most S s in total for subscribers before first puts")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--skip-damaged", action="store_true",
                        help="exit 0 even if damaged chunks had to be skipped (they are still "
                        "warned about and counted); default: exit 1 when data was lost")
    zconf.add_zenoh_args(parser)
    return parser


def config_from_args(args: argparse.Namespace) -> ReplayConfig:
    """Build a :class:`ReplayConfig` from parsed flags."""
    return ReplayConfig(
        paths=list(args.files), rate=args.rate, fast=args.fast, robots=args.robot,
        topics=args.topic or [keys.TELEMETRY], loop=args.loop,
        wait_matching_s=args.wait_matching, progress=not args.no_progress,
        skip_damaged=args.skip_damaged,
        zenoh=zconf.ZenohSettings.from_args(args),
    )


if __name__ == "__main__":  # python -m hexfault.recorder.replay (same flags as hexfault replay)
    import sys

    from hexfault.cli import setup_logging
    from hexfault.errors import HexfaultError

    _args = build_parser(argparse.ArgumentParser(prog="python -m hexfault.recorder.replay"))
    _ns = _args.parse_args()
    setup_logging("INFO")
    try:
        sys.exit(main(config_from_args(_ns)))
    except HexfaultError as _exc:
        print(f"hexfault replay: error: {_exc}", file=sys.stderr)
        sys.exit(2)
