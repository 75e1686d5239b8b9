"""CLI plumbing of the live pipeline: ``hexfault featurizer|stage1|stage2|up|eval``.

Each service keeps its flags in its own ``build_parser(parser)`` and its settings in a typed
config dataclass (``hexfault.<service>.config``); this module only mounts those parsers as
``hexfault`` subcommands and holds :class:`ZenohOptions`, the Zenoh part every service config
shares (built from the flags of :func:`hexfault.zconf.add_service_args`).
"""

from __future__ import annotations

import argparse
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from hexfault import zconf

LOG_LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR")


@dataclass
class ZenohOptions:
    """How a service reaches Zenoh.

    Attributes:
        mode: ``client`` (default), ``peer`` or ``router``; None keeps the file's.
        connect: endpoints to connect to (None: the file's, else ``tcp/127.0.0.1:7447``).
        listen: endpoints to listen on.
        zenoh_config: a Zenoh json5 file (the other fields override it).
        connect_timeout_s: keep retrying the connection at start-up for this long, s.
    """

    mode: str | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    zenoh_config: str | Path | None = None
    connect_timeout_s: float | None = None

    def to_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` (multicast scouting off unless the file turns it on)."""
        return zconf.make_config(
            mode=self.mode, connect=self.connect, listen=self.listen, file=self.zenoh_config,
            connect_timeout_s=self.connect_timeout_s,
        )

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        """From the flags of :func:`hexfault.zconf.add_zenoh_args`."""
        return cls(
            mode=args.mode, connect=args.connect, listen=args.listen,
            zenoh_config=args.zenoh_config, connect_timeout_s=args.connect_timeout,
        )

    def to_argv(self) -> list[str]:
        """The same options as command-line flags (for starting a service process)."""
        argv: list[str] = []
        if self.mode:
            argv += ["--mode", self.mode]
        for ep in self.connect or []:
            argv += ["--connect", ep]
        for ep in self.listen or []:
            argv += ["--listen", ep]
        if self.zenoh_config:
            argv += ["--zenoh-config", str(self.zenoh_config)]
        if self.connect_timeout_s is not None:
            argv += ["--connect-timeout", str(self.connect_timeout_s)]
        return argv


def default_instance(prefix: str) -> str:
    """A default instance name ``<prefix>-<host>-<pid>`` that fits ``[A-Za-z0-9_-]{1,64}``."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return f"{prefix}-{host[:32] or 'host'}-{os.getpid()}"[:64]


@dataclass
class _Entry:
    name: str
    help: str
    build: Callable[[argparse.ArgumentParser], argparse.ArgumentParser]
    run: Callable[[argparse.Namespace, argparse.ArgumentParser], int]
    aliases: list[str] = field(default_factory=list)


def _featurizer_build(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from hexfault.featurizer.main import build_parser

    return build_parser(p)


def _featurizer_run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    from hexfault.featurizer.main import config_from_args, main

    return main(config_from_args(args, p))


def _stage1_build(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from hexfault.stage1.main import build_parser

    return build_parser(p)


def _stage1_run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    from hexfault.stage1.main import config_from_args, main

    return main(config_from_args(args, p))


def _stage2_build(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from hexfault.stage2.main import build_parser

    return build_parser(p)


def _stage2_run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    from hexfault.stage2.main import config_from_args, main

    return main(config_from_args(args, p))


def _up_build(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from hexfault.launcher import build_parser

    return build_parser(p)


def _up_run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    from hexfault.launcher import config_from_args, main

    return main(config_from_args(args, p))


def _eval_build(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from hexfault.logeval import add_arguments

    p.description = (
        "Score the decisions in an MCAP recording against the simulator's ground truth: "
        "accuracy, sensitivity/specificity of fault detection, time from fault onset to the "
        "first decision naming the right joint, and false alarms per hour of healthy walking."
    )
    add_arguments(p)
    return p


def _eval_run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    from hexfault.logeval import run

    return run(args)


ENTRIES: tuple[_Entry, ...] = (
    _Entry("featurizer", "turn robot telemetry (MAVLink or Zenoh) into feature vectors",
           _featurizer_build, _featurizer_run),
    _Entry("stage1", "stage-1 forest with theta gating; publishes decisions, escalates to stage 2",
           _stage1_build, _stage1_run),
    _Entry("stage2", "a stage-2 worker answering escalations", _stage2_build, _stage2_run),
    _Entry("up", "start the whole pipeline locally with simulated robots and a live view",
           _up_build, _up_run),
    _Entry("eval", "score recorded decisions against simulator ground truth",
           _eval_build, _eval_run),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the pipeline subcommands to the ``hexfault`` command."""
    for entry in ENTRIES:
        p = subparsers.add_parser(entry.name, help=entry.help, description=entry.help)
        try:
            entry.build(p)
        except ModuleNotFoundError as exc:
            # Only a module of this package still being written; never a missing dependency.
            if not (exc.name or "").startswith("hexfault."):
                raise
            p.description = f"(not available in this build: {exc.name} is missing)"

        def func(args: argparse.Namespace, _e: _Entry = entry,
                 _p: argparse.ArgumentParser = p) -> int:
            return _e.run(args, _p)

        p.set_defaults(func=func)
