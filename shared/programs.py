"""How a program of hexfault becomes a ``hexfault`` subcommand.

Every program has the same three parts: ``build_parser(parser)`` adds its flags,
``config_from_args(args, parser)`` turns the parsed flags (and a ``--config`` file) into its
config dataclass, and ``main(config) -> int`` runs it. :func:`add_program` joins them under one
subcommand name; each program's ``cli.register`` calls it.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any


def add_program(
    subparsers: argparse._SubParsersAction,
    name: str,
    help_text: str,
    build_parser: Callable[[argparse.ArgumentParser], argparse.ArgumentParser],
    config_from_args: Callable[[argparse.Namespace, argparse.ArgumentParser], Any],
    main: Callable[[Any], int],
) -> argparse.ArgumentParser:
    """Add subcommand ``name`` running ``main(config_from_args(args, parser))``.

    ``help_text`` is the one-line help in the command list and the description until
    ``build_parser`` sets a longer one. Returns the subcommand's parser.
    """
    parser = subparsers.add_parser(name, help=help_text, description=help_text)
    build_parser(parser)

    def run(args: argparse.Namespace) -> int:
        return main(config_from_args(args, parser))

    parser.set_defaults(func=run)
    return parser
