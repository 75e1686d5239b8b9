"""The recorder service: subscribe to ``hexfault/**`` and write MCAP (see :mod:`.mcapio`).

Samples go from the Zenoh callback into a bounded queue; the main thread drains it into the
MCAP writer, so a slow disk never blocks Zenoh's threads. A full queue drops the sample and
counts it (``dropped_queue_full``); none are expected at normal load. SIGINT/SIGTERM: stop
subscribing, drain the queue, finish the file (footer), exit 0.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from hexfault import keys, zconf
from hexfault.errors import ConfigError
from hexfault.recorder import mcapio
from hexfault.service import ServiceRuntime, install_signal_handlers

log = logging.getLogger("hexfault.recorder")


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
    """

    out_dir: Path
    key: str = keys.ALL
    prefix: str = "hexfault"
    max_bytes: int | None = None
    max_seconds: float | None = None
    chunk_size: int = mcapio.DEFAULT_CHUNK_SIZE
    flush_interval_s: float = 1.0
    json_topics: tuple[str, ...] = mcapio.JSON_TOPICS_DEFAULT
    queue_size: int = 100_000
    name: str = "recorder"
    expect_within_s: float = 10.0
    health_period_s: float = 1.0
    zenoh: zconf.ZenohSettings = field(default_factory=zconf.ZenohSettings)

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
        unknown = set(self.json_topics) - set(mcapio.JSON_TOPICS_DEFAULT)
        if unknown:
            raise ConfigError(f"unknown --json-topics {sorted(unknown)}; choose from "
                              f"{', '.join(mcapio.JSON_TOPICS_DEFAULT)}")
        keys.validate_name(self.name, "recorder name")
        try:
            zenoh.KeyExpr(self.key)
        except Exception as exc:  # zenoh.ZError: not a canonical key expression
            raise ConfigError(f"invalid --key {self.key!r}: {exc}") from exc


def main(config: RecorderConfig) -> int:
    """Record until SIGINT/SIGTERM; 0 on a clean stop, 1 if writing failed."""
    config.validate()
    q: queue.Queue[tuple[str, str, bytes, int]] = queue.Queue(maxsize=config.queue_size)
    writer = mcapio.RecordingWriter(
        config.out_dir, prefix=config.prefix, max_bytes=config.max_bytes,
        max_seconds=config.max_seconds, chunk_size=config.chunk_size,
        flush_interval_s=config.flush_interval_s, json_topics=config.json_topics,
    )
    code = 0
    # Handlers first: a SIGTERM that arrives while the session opens still stops us cleanly.
    stop = threading.Event()
    install_signal_handlers(stop)
    with zconf.open_session(config.zenoh.build()) as session:
        # start=False: the liveliness token appears only once the subscriber is declared, so
        # "recorder alive" means "recording".
        rt = ServiceRuntime("recorder", config.name, session, config.health_period_s,
                            start=False, stop=stop)
        own_health = rt.health_key
        what = f"messages on {config.key}"
        rt.expect(what, config.expect_within_s)

        def on_sample(sample: zenoh.Sample) -> None:
            # Runs on a Zenoh thread: copy out and return at once.
            now = time.time_ns()
            key = str(sample.key_expr)
            rt.incr("received")
            if key != own_health:
                rt.seen(what)
            try:
                q.put_nowait((key, str(sample.encoding), sample.payload.to_bytes(), now))
            except queue.Full:
                rt.incr("dropped_queue_full")

        sub: zenoh.Subscriber | None = None
        undeclared = False
        try:
            sub = session.declare_subscriber(config.key, on_sample)
            rt.start()
            log.info("recording %s into %s", config.key, config.out_dir)
            while True:
                if rt.stop.is_set() and not undeclared:
                    sub.undeclare()  # no new samples; then drain what is queued
                    undeclared = True
                    rt.set_state("stopping")
                try:
                    item = q.get(timeout=0.1)
                except queue.Empty:
                    writer.tick()
                    if undeclared:
                        break
                    continue
                writer.write(*item)
                rt.incr("recorded")
                rt.set("queue_depth", q.qsize())
                rt.set("undecodable", writer.stats.undecodable)
                rt.set("files", len(writer.stats.files))
        except OSError as exc:
            log.error("writing the recording failed: %s", exc)
            code = 1
        except Exception:  # noqa: BLE001 - a bug must still leave a finished file behind
            log.exception("recorder failed; finishing the current file")
            code = 1
        finally:
            if sub is not None and not undeclared:
                sub.undeclare()
            writer.close()
            rt.set("files", len(writer.stats.files))
            rt.close()
    log.info("recorded %d messages (%d JSON copies, %d undecodable) into %d file(s): %s",
             writer.stats.messages, writer.stats.json_messages, writer.stats.undecodable,
             len(writer.stats.files), ", ".join(str(p) for p in writer.stats.files) or "none")
    return code


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The recorder's flags (``python -m hexfault.recorder`` and ``hexfault recorder``)."""
    if parser is None:
        parser = argparse.ArgumentParser(prog="python -m hexfault.recorder")
    parser.description = (
        "Record every hexfault message (hexfault/**) into MCAP files: the exact msgpack bytes "
        "per key, plus JSON copies (topic <key>/json) that Foxglove can display. Chunked, "
        "zstd-compressed, split by --max-bytes/--max-seconds; SIGINT/SIGTERM finish the file."
    )
    parser.add_argument("--out", "-o", metavar="DIR", default=None,
                        help="output directory (default ./recordings)")
    parser.add_argument("--key", default=keys.ALL, help=f"key expression (default {keys.ALL})")
    parser.add_argument("--prefix", default="hexfault", help="file name prefix")
    parser.add_argument("--max-bytes", type=int, default=None, metavar="N",
                        help="start a new file when the current one reaches N bytes")
    parser.add_argument("--max-seconds", type=float, default=None, metavar="S",
                        help="start a new file every S seconds")
    parser.add_argument("--chunk-size", type=int, default=mcapio.DEFAULT_CHUNK_SIZE,
                        metavar="N", help="MCAP chunk size, bytes (default 256 KiB)")
    parser.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                        help="close a chunk at least every S s: the most a SIGKILL loses "
                        "(default 1)")
    parser.add_argument("--json-topics", default=",".join(mcapio.JSON_TOPICS_DEFAULT),
                        metavar="LIST", help="comma-separated topics that get a JSON copy "
                        "(default all: %(default)s)")
    parser.add_argument("--no-json", action="store_true", help="record raw bytes only")
    parser.add_argument("--queue-size", type=int, default=100_000, metavar="N",
                        help="receive queue bound, samples (overflow is counted and dropped)")
    parser.add_argument("--instance", "--name", dest="name", default="recorder", metavar="NAME",
                        help="instance name in health/liveliness keys (default recorder)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    parser.add_argument("--expect-within", type=float, default=10.0, metavar="S",
                        help="log an ERROR if nothing arrives for S s (default 10)")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="JSON file of settings named like the flags; flags win")
    zconf.add_zenoh_args(parser)
    return parser


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> RecorderConfig:
    """Merge ``--config`` and build a :class:`RecorderConfig`."""
    zconf.apply_config_file(args, parser)
    topics = () if args.no_json else tuple(t for t in str(args.json_topics).split(",") if t)
    return RecorderConfig(
        out_dir=Path(args.out or "recordings"), key=args.key, prefix=args.prefix,
        max_bytes=args.max_bytes, max_seconds=args.max_seconds, chunk_size=args.chunk_size,
        flush_interval_s=args.flush_interval, json_topics=topics, queue_size=args.queue_size,
        name=args.name, expect_within_s=args.expect_within, health_period_s=args.health_period,
        zenoh=zconf.ZenohSettings.from_args(args),
    )
