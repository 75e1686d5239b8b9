"""Command line of the router service: its flags (:func:`build_parser`), the config they
make (:func:`config_from_args` -> :class:`~hexfault.router.config.RouterConfig`) and
``hexfault router`` (:func:`register`).
"""

from __future__ import annotations

import argparse

from hexfault.programs import add_program
from hexfault.router.config import RouterConfig
from hexfault.router.main import main
from hexfault.runtime import zconf
from hexfault.runtime.realtime import add_realtime_args, affinity_from_args, latency_from_args

HELP = "run a Zenoh router (Python, router mode)"


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The router's flags (shared by ``python -m hexfault.router`` and ``hexfault router``)."""
    parser.description = (
        "Run a Zenoh router for hexfault (a Python session in router mode). Clients connect "
        "to its --listen endpoints; --connect links it to other routers (mesh)."
    )
    parser.add_argument(
        "--config", metavar="FILE", default=None,
        help="JSON file of settings named like the flags (listen, connect, name, ...)",
    )
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", default=None,
        help=f"endpoint to listen on (repeatable; default {zconf.DEFAULT_ROUTER_LISTEN}; "
        "use tcp/0.0.0.0:7447 to serve other machines)",
    )
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", default=None,
        help="another router to link to, e.g. tcp/10.0.1.2:7447 (repeatable)",
    )
    parser.add_argument("--zenoh-config", metavar="FILE", default=None,
                        help="Zenoh json5 config file (deploy/zenoh/edge-router.json5: mutual "
                        "TLS and access control); the flags override it")
    zconf.add_tls_args(parser)
    parser.add_argument("--instance", "--name", dest="name", default="edge", metavar="NAME",
                        help="instance name in health/liveliness keys (default edge)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    add_realtime_args(parser)
    return parser


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> RouterConfig:
    """Merge ``--config`` into the flags and build a :class:`RouterConfig`."""
    zconf.apply_config_file(args, parser)
    return RouterConfig(
        zenoh=zconf.ZenohOptions(listen=args.listen, connect=args.connect,
                                 zenoh_config=args.zenoh_config,
                                 tls=zconf.TlsFiles.from_args(args)),
        name=args.name, health_period_s=args.health_period,
        cpu_dma_latency_us=latency_from_args(args),
        cpu_affinity=affinity_from_args(args),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault router`` to the ``hexfault`` command."""
    add_program(subparsers, "router", HELP, build_parser, config_from_args, main)
