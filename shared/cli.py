"""The ``hexfault`` command: a thin dispatcher over subcommand modules.

Each module listed in :data:`SUBCOMMAND_MODULES` exposes ``register(subparsers)``, which adds
its subcommands and sets ``func`` (a callable taking the parsed namespace and returning an exit
code) as the parser default. Keeping registration in the owning module means the CLI table
never needs editing when a subcommand's flags change.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from hexfault import __version__
from hexfault.errors import HexfaultError

SUBCOMMAND_MODULES: tuple[str, ...] = (
    "hexfault.commands",  # train, predict, benchmark, demo
    "hexfault.forest_cli",  # bench inference
    "hexfault.simulator.cli",  # simulate, sim
    "hexfault.recorder.cli",  # recorder, replay, mcap, router
    "hexfault.pipeline_cli",  # up, featurizer, stage1, stage2, eval
)


LOG_LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR")
LOG_LEVEL_HELP = "logging verbosity (logs go to stderr)"


def _add_log_level_everywhere(parser: argparse.ArgumentParser) -> None:
    """Accept ``--log-level`` after every (sub)subcommand too, as ``python -m hexfault.X`` does.

    The copies default to ``SUPPRESS``: argparse copies a subparser's namespace over the top
    level's, so a real default here would overwrite ``hexfault --log-level X cmd``. A parser
    that already has the flag (its own definition) is left alone.
    """
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        for sub in dict.fromkeys(action.choices.values()):  # aliases map to one parser
            if "--log-level" not in sub._option_string_actions:
                sub.add_argument(
                    "--log-level", default=argparse.SUPPRESS, choices=LOG_LEVELS,
                    help=f"{LOG_LEVEL_HELP}; also accepted before the subcommand",
                )
            _add_log_level_everywhere(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hexfault",
        description="Real-time joint fault detection and diagnosis for 18-joint hexapod robots.",
    )
    parser.add_argument("--version", action="version", version=f"hexfault {__version__}")
    parser.add_argument(
        "--log-level", default="INFO", choices=LOG_LEVELS, help=LOG_LEVEL_HELP,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            # Only tolerate the module itself being absent (work in progress), never a
            # missing dependency inside it.
            if exc.name != name:
                raise
            continue
        module.register(sub)
    _add_log_level_everywhere(parser)
    return parser


def setup_logging(level: str) -> None:
    """One log format for every hexfault process: time, level, process name, message."""
    logging.basicConfig(
        level=getattr(logging, level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except HexfaultError as exc:
        print(f"hexfault {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
