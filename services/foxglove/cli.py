"""Command line of the Foxglove bridge: its flags (:func:`build_parser`), the config they make
(:func:`config_from_args` -> :class:`~hexfault.foxglove.config.FoxgloveConfig`) and
``hexfault foxglove`` (:func:`register`).
"""

from __future__ import annotations

import argparse

from hexfault.foxglove.config import DEFAULT_PORT, FoxgloveConfig
from hexfault.programs import add_program
from hexfault.runtime import zconf

HELP = "show the fleet live in Foxglove or Lichtblick (WebSocket bridge, foxglove.sdk.v1)"


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The bridge's flags (shared by ``python -m hexfault.foxglove`` and ``hexfault foxglove``)."""
    parser.description = (
        "Bridge hexfault's Zenoh traffic to a Foxglove WebSocket server (foxglove-sdk, "
        "protocol foxglove.sdk.v1). In the Foxglove app or Lichtblick choose 'Open "
        "connection' -> 'Foxglove WebSocket' -> ws://HOST:PORT, then import the layout "
        "deploy/foxglove/hexfault.json. Channels: the JSON copy of every payload as in a "
        "recording (hexfault/<robot>/fault/json, .../telemetry/json, hexfault/health/.../json"
        "...; same schemas), hexfault/scene (foxglove.SceneUpdate: every robot in 3D, the "
        "suspected or faulty joint in colour) and hexfault/log (foxglove.Log: each fault-state "
        "change); state changes also show as the connection's status messages."
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, metavar="PORT",
                        help=f"WebSocket port (default {DEFAULT_PORT}, Foxglove's default; 0: "
                        "any free port, logged)")
    parser.add_argument("--host", default="127.0.0.1", metavar="ADDR",
                        help="address to bind (default 127.0.0.1; 0.0.0.0 serves other "
                        "machines: the WebSocket has no authentication)")
    parser.add_argument("--robot", action="append", default=None, metavar="ID",
                        help="bridge only this robot (repeatable; default every robot)")
    parser.add_argument("--scene-period", type=float, default=0.2, metavar="S",
                        help="at most one 3D scene per robot every S s (default 0.2)")
    parser.add_argument("--queue-size", type=int, default=10_000, metavar="N",
                        help="receive queue bound, samples (overflow is counted and dropped)")
    parser.add_argument("--instance", "--name", dest="name", default="foxglove", metavar="NAME",
                        help="instance name in health/liveliness keys (default foxglove)")
    parser.add_argument("--health-period", type=float, default=1.0, metavar="S",
                        help="health publication period, s (default 1)")
    parser.add_argument("--layout-out", metavar="FILE", default=None,
                        help="write the Foxglove/Lichtblick layout for the --robot ids "
                        "(default r1 r2; the file deploy/foxglove/hexfault.json) to FILE and "
                        "exit")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="JSON file of settings named like the flags; flags win")
    zconf.add_zenoh_args(parser)
    return parser


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> FoxgloveConfig:
    """Merge ``--config`` and build a :class:`FoxgloveConfig`."""
    zconf.apply_config_file(args, parser)
    return FoxgloveConfig(
        host=args.host, port=args.port, robots=args.robot, name=args.name,
        scene_period_s=args.scene_period, queue_size=args.queue_size,
        health_period_s=args.health_period, zenoh=zconf.ZenohOptions.from_args(args),
        layout_out=args.layout_out,
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault foxglove`` to the ``hexfault`` command."""
    from hexfault.foxglove.main import main

    add_program(subparsers, "foxglove", HELP, build_parser, config_from_args, main)
