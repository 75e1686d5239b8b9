"""Command line of the stage1 service: its flags (:func:`build_parser`), the config they
make (:func:`config_from_args` -> :class:`~hexfault.stage1.config.Stage1Config`) and
``hexfault stage1`` (:func:`register`).
"""

from __future__ import annotations

import argparse

from hexfault.errors import ConfigError
from hexfault.programs import add_program
from hexfault.runtime import keys, zconf
from hexfault.runtime.realtime import affinity_from_args, latency_from_args
from hexfault.runtime.recovery import DEFAULT_DECISION_CACHE
from hexfault.stage1.config import DEFAULT_STAGE2_TIMEOUT_S, Stage1Config
from hexfault.stage1.main import SERVICE, main

HELP = "stage-1 forest with theta gating; publishes decisions, escalates to stage 2"


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of stage 1 (``python -m hexfault.stage1`` and ``hexfault stage1``)."""
    parser.description = (
        "Stage 1 of the Two-Stage Random Forest: computes P1 for every feature vector on "
        "hexfault/<robot>/features and publishes one decision per vector on "
        "hexfault/<robot>/fault. When max P1 <= theta it asks a stage-2 worker "
        "(asynchronously, with a deadline); with no worker alive, or no answer in time, it "
        "answers alone and marks the decision degraded."
    )
    zconf.add_service_args(parser, robot="many", model=True)
    parser.add_argument(
        "--stage2-timeout", type=float, default=DEFAULT_STAGE2_TIMEOUT_S, metavar="S",
        help=f"escalation deadline, s (default {DEFAULT_STAGE2_TIMEOUT_S})",
    )
    parser.add_argument("--instance", default=None, metavar="NAME",
                        help="name in health/liveliness keys (default: the robot id)")
    parser.add_argument("--expect-within", type=float, default=5.0, metavar="S",
                        help="report 'starved' when no feature vector came for S s (default 5)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    parser.add_argument("--drain-timeout", type=float, default=1.0, metavar="S",
                        help="on SIGINT/SIGTERM wait this long for open escalations (default 1)")
    parser.add_argument("--decision-cache", type=int, default=DEFAULT_DECISION_CACHE,
                        metavar="N", help="decisions kept per robot so a recorder recovers "
                        "those a partition made it miss (default "
                        f"{DEFAULT_DECISION_CACHE}: 60 s at 10 Hz; 0: no cache)")
    g = parser.add_argument_group(
        "fault state (hexfault/<robot>/status; defaults come from the bundle, see "
        "docs/diagnosis.md)")
    g.add_argument("--auto-clear", type=float, default=None, metavar="S",
                   help="clear a latched fault after S s of healthy evidence (default: never; "
                        "only a reset query on hexfault/<robot>/status/reset clears it)")
    g.add_argument("--stale-after", type=float, default=None, metavar="S",
                   help="state 'stale' after S s without a decision (default 2)")
    g.add_argument("--diagnosis", action="append", default=[], metavar="NAME=VALUE",
                   help="any other fault-state parameter (docs/diagnosis.md), e.g. "
                        "declare_p=0.995, unsteady_hold_s=0.5 (hold a declaration 0.5 s on "
                        "rough ground and in a walk's first seconds), declare_hold_s=0.5 "
                        "(always) or evidence_weight=0.8 (repeatable)")
    return parser


def diagnosis_overrides(args: argparse.Namespace) -> dict[str, float]:
    """``--auto-clear``, ``--stale-after`` and ``--diagnosis NAME=VALUE`` as one map."""
    out: dict[str, float] = {}
    for item in getattr(args, "diagnosis", None) or []:
        name, sep, value = str(item).partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--diagnosis wants NAME=NUMBER, got {item!r}") from None
    if getattr(args, "auto_clear", None) is not None:
        out["auto_clear_s"] = float(args.auto_clear)
    if getattr(args, "stale_after", None) is not None:
        out["stale_after_s"] = float(args.stale_after)
    from hexfault.diagnosis import TrackerParams

    TrackerParams.from_dict(out)  # names and ranges checked now, not after the model loads
    return out


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Stage1Config:
    """Merge ``--config`` into the flags and build a :class:`Stage1Config`."""
    zconf.apply_config_file(args, parser)
    if args.decision_cache < 0:
        raise ConfigError("--decision-cache must be >= 0")
    if not args.model:
        raise ConfigError("--model DIR is required (a bundle written by `hexfault train`)")
    robots = args.robot or []
    if isinstance(robots, str):  # a config file may give one id
        robots = [robots]
    for r in robots:
        keys.validate_robot_id(r)
    if args.expect_within <= 0 or args.health_period <= 0 or args.drain_timeout < 0:
        raise ConfigError("--expect-within and --health-period must be > 0, --drain-timeout >= 0")
    instance = args.instance or (robots[0] if len(robots) == 1 else keys.default_instance(SERVICE))
    return Stage1Config(
        model=args.model, robots=list(robots), instance=instance,
        zenoh=zconf.ZenohOptions.from_args(args), stage2_timeout_s=args.stage2_timeout,
        expect_within_s=args.expect_within, health_period_s=args.health_period,
        drain_timeout_s=args.drain_timeout, cpu_dma_latency_us=latency_from_args(args),
        cpu_affinity=affinity_from_args(args), decision_cache=args.decision_cache,
        diagnosis=diagnosis_overrides(args),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault stage1`` to the ``hexfault`` command."""
    add_program(subparsers, "stage1", HELP, build_parser, config_from_args, main)
