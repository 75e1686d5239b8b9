"""Command line of the stage2 service: its flags (:func:`build_parser`), the config they
make (:func:`config_from_args` -> :class:`~hexfault.stage2.config.Stage2Config`) and
``hexfault stage2`` (:func:`register`).
"""

from __future__ import annotations

import argparse

from hexfault.errors import ConfigError
from hexfault.programs import add_program
from hexfault.runtime import keys, zconf
from hexfault.runtime.realtime import affinity_from_args, latency_from_args
from hexfault.stage2.config import Stage2Config
from hexfault.stage2.main import SERVICE, main

HELP = "a stage-2 worker answering escalations"


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of the stage-2 worker (``python -m hexfault.stage2`` and ``hexfault stage2``)."""
    parser.description = (
        "A stage-2 worker: answers escalations of every robot (queryable on "
        f"{keys.ALL_ESCALATION}) with the stage-2 forest of a model bundle. Run several for "
        "redundancy; each escalation is answered by exactly one of them."
    )
    zconf.add_service_args(parser, model=True)
    parser.add_argument("--instance", default=None, metavar="NAME",
                        help="worker name in health/liveliness keys (default stage2-<host>-<pid>)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    parser.add_argument("--drain-timeout", type=float, default=2.0, metavar="S",
                        help="on SIGINT/SIGTERM wait this long for queries in progress "
                        "(default 2)")
    return parser


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Stage2Config:
    """Merge ``--config`` into the flags and build a :class:`Stage2Config`."""
    zconf.apply_config_file(args, parser)
    if not args.model:
        raise ConfigError("--model DIR is required (a bundle written by `hexfault train`)")
    if args.health_period <= 0 or args.drain_timeout < 0:
        raise ConfigError("--health-period must be > 0 and --drain-timeout >= 0")
    return Stage2Config(
        model=args.model,
        instance=args.instance or keys.default_instance(SERVICE),
        zenoh=zconf.ZenohOptions.from_args(args),
        health_period_s=args.health_period,
        drain_timeout_s=args.drain_timeout,
        cpu_dma_latency_us=latency_from_args(args),
        cpu_affinity=affinity_from_args(args),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault stage2`` to the ``hexfault`` command."""
    add_program(subparsers, "stage2", HELP, build_parser, config_from_args, main)
