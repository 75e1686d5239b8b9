"""Command line of the featurizer service: its flags (:func:`build_parser`), the config they
make (:func:`config_from_args` -> :class:`~hexfault.featurizer.config.FeaturizerConfig`) and
``hexfault featurizer`` (:func:`register`).
"""

from __future__ import annotations

import argparse

from hexfault.errors import ConfigError
from hexfault.features.streaming import FEATURE_SETS, columns_of
from hexfault.featurizer.config import DEFAULT_RATE_HZ, FeaturizerConfig
from hexfault.featurizer.main import SERVICE, main
from hexfault.inference.bundle import read_manifest
from hexfault.programs import add_program
from hexfault.runtime import keys, zconf
from hexfault.runtime.realtime import affinity_from_args, latency_from_args

HELP = "turn robot telemetry (MAVLink or Zenoh) into feature vectors"


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of the featurizer (``python -m hexfault.featurizer`` and ``hexfault featurizer``)."""
    parser.description = (
        "Turn robot telemetry into the model's feature vectors: reads MAVLink "
        "(--source mavlink:udpin:127.0.0.1:14550, a serial device or a .tlog) or "
        "hexfault/<robot>/telemetry on Zenoh (--source zenoh), and publishes feature vectors "
        "on hexfault/<robot>/features at --rate Hz of source time."
    )
    zconf.add_service_args(parser, robot="many", model=True)
    parser.add_argument(
        "--source", default="zenoh", metavar="SRC",
        help="'zenoh' (default) or 'mavlink:<pymavlink url>' (then exactly one --robot)",
    )
    parser.add_argument("--feature-set", choices=FEATURE_SETS, default=None,
                        help="feature set (default: the model's, else paper)")
    parser.add_argument("--sample-interval", type=float, default=None, metavar="S",
                        help="sample interval, s (default: the model's, else 1.0); required "
                        "with a model trained on rows of unknown interval (a CSV without t)")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                        help=f"feature vectors per second per robot (default {DEFAULT_RATE_HZ})")
    parser.add_argument("--window", type=float, default=None, metavar="S",
                        help="longest extended-feature window, s (default: the featurizer's)")
    parser.add_argument("--no-publish-telemetry", action="store_true",
                        help="with a MAVLink source, do not republish samples on Zenoh")
    parser.add_argument("--instance", default=None, metavar="NAME",
                        help="name in health/liveliness keys (default: the robot id)")
    parser.add_argument("--expect-within", type=float, default=5.0, metavar="S",
                        help="report 'starved' when no telemetry came for S s (default 5)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    m = parser.add_argument_group("MAVLink input (--source mavlink:...)")
    m.add_argument("--mavlink-system-id", type=int, default=None, metavar="N",
                   help="accept only this system id (default: the first one heard); other "
                   "senders' packets are counted in dropped_mavlink_system_id")
    m.add_argument("--mavlink-component-id", type=int, default=1, metavar="N",
                   help="accept only this component id (default 1; -1: any)")
    m.add_argument("--mavlink-signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex digits): unsigned or wrongly signed "
                   "frames are rejected (dropped_mavlink_signature)")
    m.add_argument("--mavlink-any-host", action="store_true",
                   help="allow a udpin: source on a non-loopback address (default: refused; "
                   "the robot's own autopilot link is loopback or serial)")
    return parser


def config_from_args(
    args: argparse.Namespace, parser: argparse.ArgumentParser
) -> FeaturizerConfig:
    """Merge ``--config`` into the flags and build a :class:`FeaturizerConfig`."""
    zconf.apply_config_file(args, parser)
    feature_set, interval = args.feature_set, args.sample_interval
    if interval is not None and not interval > 0:
        raise ConfigError(f"--sample-interval must be > 0 s, got {interval}")
    if args.model:
        manifest = read_manifest(args.model)
        feature_set = feature_set or str(manifest["feature_set"])
        if interval is None:
            recorded = manifest["sample_interval_s"]
            if recorded is None:
                # The slopes are per-sample differences: the wrong interval gives the model
                # features on another scale, so refuse rather than assume 1 s.
                raise ConfigError(
                    f"model {args.model} records its sample interval as unknown (it was "
                    "trained on rows without a t column): pass --sample-interval S, the "
                    "seconds between the rows it was trained on"
                )
            interval = float(recorded)
        if feature_set != manifest["feature_set"]:
            raise ConfigError(f"--feature-set {feature_set} but the model uses "
                              f"{manifest['feature_set']}")
        # Fail at start, not by stage 1 dropping every vector: the model must have been
        # trained on exactly the columns this featurizer computes.
        ours = list(columns_of(feature_set))
        theirs = [str(c) for c in manifest.get("feature_columns", [])]
        if ours != theirs:
            diff = sorted(set(ours) ^ set(theirs))[:5]
            raise ConfigError(
                f"model {args.model} was trained on {len(theirs)} {feature_set} columns, this "
                f"featurizer computes {len(ours)} (differing: {', '.join(diff) or 'order'}); "
                "retrain the model with this version"
            )
    robots = args.robot or []
    if isinstance(robots, str):
        robots = [robots]
    for r in robots:
        keys.validate_robot_id(r)
    if args.expect_within <= 0 or args.health_period <= 0:
        raise ConfigError("--expect-within and --health-period must be > 0")
    instance = args.instance or (robots[0] if len(robots) == 1 else keys.default_instance(SERVICE))
    return FeaturizerConfig(
        source=args.source, robots=list(robots), feature_set=feature_set or "paper",
        sample_interval_s=interval or 1.0, model=args.model, rate_hz=args.rate,
        window_s=args.window, publish_telemetry=not args.no_publish_telemetry,
        instance=instance, zenoh=zconf.ZenohOptions.from_args(args),
        expect_within_s=args.expect_within, health_period_s=args.health_period,
        cpu_dma_latency_us=latency_from_args(args),
        cpu_affinity=affinity_from_args(args),
        mavlink_system_id=args.mavlink_system_id,
        mavlink_component_id=(None if args.mavlink_component_id == -1
                              else args.mavlink_component_id),
        mavlink_signing_key=args.mavlink_signing_key, mavlink_any_host=args.mavlink_any_host,
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault featurizer`` to the ``hexfault`` command."""
    add_program(subparsers, "featurizer", HELP, build_parser, config_from_args, main)
