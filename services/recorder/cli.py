"""Command line of the recorder: ``hexfault recorder``, ``replay`` and ``mcap info|recover``.

The recorder's flags (:func:`build_parser`, :func:`config_from_args` ->
:class:`~hexfault.recorder.config.RecorderConfig`) and replay's
(:func:`build_replay_parser`, :func:`replay_config_from_args` ->
:class:`~hexfault.recorder.config.ReplayConfig`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hexfault.programs import add_program
from hexfault.recorder import info as mcap_info
from hexfault.recorder import main as recorder_main
from hexfault.recorder import repair, writer
from hexfault.recorder import replay as replay_mod
from hexfault.recorder.config import REPLAY_TOPICS, RecorderConfig, ReplayConfig
from hexfault.runtime import keys, recording, zconf


def _run_info(args: argparse.Namespace) -> int:
    for path in args.files:
        fi = mcap_info.info(path, verify=args.verify)
        print(json.dumps(fi.to_dict()) if args.json else mcap_info.format_info(fi))
    return 0


def _run_recover(args: argparse.Namespace) -> int:
    report = repair.recover(args.file, args.output)
    print(json.dumps(report.__dict__) if args.json else f"{args.output}: {report.summary()}")
    return 0


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The recorder's flags (``python -m hexfault.recorder`` and ``hexfault recorder``)."""
    parser.description = (
        "Record every hexfault message (hexfault/**) into MCAP files: the exact msgpack bytes "
        "per key, plus JSON copies (topic <key>/json, schemas Foxglove and Lichtblick parse) "
        "and two Foxglove views: hexfault/scene (foxglove.SceneUpdate, the robots in 3D) and "
        "hexfault/log (foxglove.Log, fault-state changes); open the file with the layout "
        "deploy/foxglove/hexfault.json. Chunked, zstd-compressed, split by "
        "--max-bytes/--max-seconds; SIGINT/SIGTERM finish the file."
    )
    parser.add_argument("--out", "-o", metavar="DIR", default=None,
                        help="output directory (default ./recordings)")
    parser.add_argument("--key", default=keys.ALL, help=f"key expression (default {keys.ALL})")
    parser.add_argument("--prefix", default="hexfault", help="file name prefix")
    parser.add_argument("--max-bytes", type=int, default=None, metavar="N",
                        help="start a new file when the current one reaches N bytes")
    parser.add_argument("--max-seconds", type=float, default=None, metavar="S",
                        help="start a new file every S seconds")
    parser.add_argument("--chunk-size", type=int, default=recording.DEFAULT_CHUNK_SIZE,
                        metavar="N", help="MCAP chunk size, bytes (default 256 KiB)")
    parser.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                        help="close a chunk at least every S s: the most a SIGKILL loses "
                        "(default 1)")
    parser.add_argument("--json-topics", default=",".join(writer.JSON_TOPICS_DEFAULT),
                        metavar="LIST", help="comma-separated topics that get a JSON copy "
                        "(default all: %(default)s)")
    parser.add_argument("--no-json", action="store_true", help="record raw bytes only")
    parser.add_argument("--no-foxglove", action="store_true",
                        help="do not add the Foxglove views (hexfault/scene: foxglove."
                        "SceneUpdate of every robot; hexfault/log: foxglove.Log of every "
                        "fault-state change)")
    parser.add_argument("--queue-size", type=int, default=100_000, metavar="N",
                        help="receive queue bound, samples (overflow is counted and dropped)")
    parser.add_argument("--instance", "--name", dest="name", default="recorder", metavar="NAME",
                        help="instance name in health/liveliness keys (default recorder)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    parser.add_argument("--expect-within", type=float, default=10.0, metavar="S",
                        help="log an ERROR if nothing arrives for S s (default 10)")
    parser.add_argument("--no-recover", action="store_true",
                        help="take decisions as they come, without recovering those a "
                        "partition made us miss from stage 1's cache (default: recover)")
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
        zenoh=zconf.ZenohOptions.from_args(args), recover=not args.no_recover,
        foxglove=not args.no_foxglove,
    )


def build_replay_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The replay flags (``hexfault replay``)."""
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
                        help="only this topic (repeatable; default telemetry); status: the "
                        "recorded fault states (hexfault/<robot>/status) for status watchers, "
                        "best with no live stage 1 serving those robots (watchers would see "
                        "both; a replay answers no status query, reset or ack)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--wait-matching", type=float, default=1.0, metavar="S",
                        help="wait at most S seconds in total for subscribers before the first "
                        "put on each key (default %(default)s s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--skip-damaged", action="store_true",
                        help="exit 0 even if damaged chunks had to be skipped (they are still "
                        "warned about and counted); default: exit 1 when data was lost")
    zconf.add_zenoh_args(parser)
    return parser


def replay_config_from_args(args: argparse.Namespace) -> ReplayConfig:
    """Build a :class:`ReplayConfig` from parsed flags."""
    return ReplayConfig(
        paths=list(args.files), rate=args.rate, fast=args.fast, robots=args.robot,
        topics=args.topic or [keys.TELEMETRY], loop=args.loop,
        wait_matching_s=args.wait_matching, progress=not args.no_progress,
        skip_damaged=args.skip_damaged,
        zenoh=zconf.ZenohOptions.from_args(args),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault recorder``, ``replay`` and ``mcap info|recover``."""
    add_program(subparsers, "recorder", "record hexfault/** into MCAP files", build_parser,
                config_from_args, recorder_main.main)
    add_program(subparsers, "replay", "publish a recording back into Zenoh", build_replay_parser,
                lambda args, _parser: replay_config_from_args(args), replay_mod.main)

    mcap = subparsers.add_parser("mcap", help="inspect or repair MCAP recordings",
                                 description="Inspect or repair hexfault MCAP recordings.")
    msub = mcap.add_subparsers(dest="mcap_command", metavar="ACTION", required=True)
    pi = msub.add_parser("info", help="channels, message counts, time range",
                         description="Print channels, message counts and time range of MCAP "
                         "files; unfinished files are read up to their last complete chunk.")
    pi.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap")
    pi.add_argument("--json", action="store_true", help="one JSON object per file")
    pi.add_argument("--verify", action="store_true",
                    help="read and CRC-check every chunk instead of trusting the summary "
                    "(finds damaged chunks in a finished file; slower)")
    pi.set_defaults(func=_run_info)
    pr = msub.add_parser("recover", help="rewrite the complete chunks of a broken file",
                         description="Rewrite every complete, undamaged chunk of an MCAP file "
                         "whose writer was killed (no footer) or whose chunks are damaged into a "
                         "new, properly finished file. Damaged chunks are skipped (reading "
                         "resynchronises on the next chunk) and counted; exit 0 when the output "
                         "was written, 2 when the input is not MCAP.")
    pr.add_argument("file", type=Path, metavar="BROKEN.mcap")
    pr.add_argument("-o", "--output", type=Path, required=True, metavar="FIXED.mcap")
    pr.add_argument("--json", action="store_true", help="print the counts as JSON")
    pr.set_defaults(func=_run_recover)
