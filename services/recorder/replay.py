"""``hexfault replay``: publish recorded payloads back into Zenoh.

Reads the raw channels of one or more MCAP files (a split recording in order; unfinished files
are read up to their last complete chunk), and puts each message's exact bytes on its original
key with its original Zenoh encoding (``--topic`` picks telemetry, features, fault, truth,
health and/or status; fault states are only published: a replay answers no query). Timing: the
original gaps between receive times (``log_time``) by default, divided by ``--rate``, or none
with ``--fast``. JSON copy channels are never replayed.

Bad input is never silent. A missing, empty or non-MCAP file is an error before anything is
published (exit 2). A damaged chunk inside a file is skipped with a warning naming the file,
byte offset and chunk, and the chunks after it are still replayed; the final line counts what
was skipped, and the exit code is 1 (data was lost) unless ``--skip-damaged`` says that is
acceptable. A file that simply ends inside its last record (a recorder killed without a footer)
is replayed up to its last complete chunk with a warning and exit 0: that is the documented
state of an unfinished recording. If no message at all could be read, the exit code is 2.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from hexfault.errors import DataFormatError
from hexfault.progress import Progress
from hexfault.recorder import info as mcap_info
from hexfault.recorder.config import ReplayConfig
from hexfault.runtime import keys, recording, zconf
from hexfault.runtime.service import install_signal_handlers
from hexfault.shutdown import wait_stop

log = logging.getLogger("hexfault.replay")


def _selected(channel_topic: str, meta: dict[str, str], cfg: ReplayConfig) -> bool:
    if meta.get(recording.META_KIND) in ("json", "foxglove") or channel_topic.endswith(
            recording.JSON_SUFFIX):
        return False  # copies and Foxglove views: not payloads of hexfault
    key = meta.get(recording.META_KEY, channel_topic)
    kind = recording.topic_kind(key)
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
        if not recording.has_footer(p):
            return 0  # would need a full read (and its warnings) just for the progress bar
        fi = mcap_info.info(p)
        total += sum(c.messages for c in fi.channels if _selected(c.topic, {}, cfg))
    return total


@dataclass
class ReplayStats:
    """Counts of one replay (the read counts are of the first pass over the files)."""

    sent: int = 0
    read: int = 0
    files: int = 0
    unread: recording.ReadTotals = field(default_factory=recording.ReadTotals)

    @property
    def lost_data(self) -> bool:
        """Something inside a file could not be read (not counting an unfinished tail)."""
        return self.unread.lost_data

    def add(self, result: recording.StreamResult) -> None:
        """Fold one file's read result in."""
        self.files += 1
        self.read += result.messages
        self.unread.add(result)

    def line(self, seconds: float) -> str:
        """The final report line."""
        u = self.unread
        return (f"replayed {self.sent} messages in {seconds:.2f} s from {self.files} file(s) "
                f"({self.read} messages read); skipped {u.damaged_chunks} damaged chunk(s) "
                f"({u.skipped_bytes} bytes) in {u.files_damaged} file(s), "
                f"{u.orphaned_messages} message(s) of lost channels, "
                f"{u.truncated_files} truncated file(s)")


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
            results: list[recording.StreamResult] = []
            with Progress(total, "replay", enabled=cfg.progress and total > 0) as bar:
                for _schema, channel, msg in recording.iter_files(list(cfg.paths), results):
                    if stop.is_set():
                        break
                    meta = dict(channel.metadata)
                    if not _selected(channel.topic, meta, cfg):
                        continue
                    key = meta.get(recording.META_KEY, channel.topic)
                    encoding = meta.get(recording.META_ENCODING) or "zenoh/bytes"
                    if not cfg.fast:
                        if first_log is None:
                            first_log, pass_start_wall = msg.log_time, time.monotonic()
                        assert pass_start_wall is not None
                        due = pass_start_wall + (msg.log_time - first_log) / 1e9 / cfg.rate
                        delay = due - time.monotonic()
                        # Sliced: a gap in the log must not delay a SIGTERM.
                        if delay > 0 and wait_stop(stop, delay):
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
    with zconf.open_session(config.zenoh.to_config()) as session:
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


if __name__ == "__main__":  # python -m hexfault.recorder.replay: the same as hexfault replay
    import sys

    from hexfault.cli import main as _cli_main

    sys.exit(_cli_main(["replay", *sys.argv[1:]]))
