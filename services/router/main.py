"""The hexfault Zenoh router: a Python session in router mode (no separate binary needed).

Robots and edge workers connect to it in client mode. Routers link into a mesh by connecting
to each other (``--connect tcp/<other-router>:7447``); see ``docs/deploy.md``.
"""

from __future__ import annotations

import argparse
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

from hexfault import keys, zconf
from hexfault.realtime import add_realtime_args, affinity_from_args, latency_from_args
from hexfault.service import ServiceRuntime, install_signal_handlers

log = logging.getLogger("hexfault.router")


@dataclass
class RouterConfig:
    """Router settings.

    Attributes:
        listen: endpoints to listen on (default ``tcp/127.0.0.1:7447``).
        connect: other routers to link to (mesh).
        zenoh_config: optional Zenoh json5 file (flags override it).
        name: instance name in health/liveliness keys.
        health_period_s: health publication period, s.
        cpu_dma_latency_us: CPU wake-up latency limit held while running, µs
            (:mod:`hexfault.realtime`); None: not held.
        cpu_affinity: CPUs the router's threads run on; None: any.
    """

    listen: list[str] | None = None
    connect: list[str] | None = None
    zenoh_config: str | Path | None = None
    name: str = "edge"
    health_period_s: float = 1.0
    cpu_dma_latency_us: int | None = None
    cpu_affinity: frozenset[int] | None = None


def main(config: RouterConfig) -> int:
    """Run the router until SIGINT/SIGTERM; returns the exit code (0 on a clean stop)."""
    keys.validate_name(config.name, "router name")
    zc = zconf.make_config(
        mode="router", connect=config.connect, listen=config.listen, file=config.zenoh_config,
        default_mode="router",
    )
    eps = zconf.endpoints_of(zc)
    # Handlers first: a SIGTERM that arrives while the session opens still stops us cleanly.
    stop = threading.Event()
    install_signal_handlers(stop)
    with zconf.open_session(zc) as session:
        with ServiceRuntime("router", config.name, session, config.health_period_s,
                            stop=stop, cpu_dma_latency_us=config.cpu_dma_latency_us,
                            cpu_affinity=config.cpu_affinity) as rt:
            # "listening" is printed to stderr once the session is open: tests and `hexfault up`
            # wait for the TCP port instead of parsing logs.
            log.info("router %s listening on %s, linked to %s", config.name,
                     ", ".join(eps["listen"]), ", ".join(eps["connect"]) or "nothing")
            while not rt.stop.wait(0.5):
                pass
    return 0


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The router's flags (shared by ``python -m hexfault.router`` and ``hexfault router``)."""
    if parser is None:
        parser = argparse.ArgumentParser(prog="python -m hexfault.router")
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
                        help="Zenoh json5 config file; the flags override it")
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
        listen=args.listen, connect=args.connect, zenoh_config=args.zenoh_config,
        name=args.name, health_period_s=args.health_period,
        cpu_dma_latency_us=latency_from_args(args),
        cpu_affinity=affinity_from_args(args),
    )
