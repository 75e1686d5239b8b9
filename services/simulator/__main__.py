"""``python -m hexfault.simulator {simulate,sim} ...``: the simulator's commands on their own.

The same subcommands as ``hexfault simulate`` / ``hexfault sim`` (this only parses flags), for
running the simulator as its own process without the rest of the CLI.
"""

from __future__ import annotations

import argparse
import sys

from hexfault.cli import setup_logging
from hexfault.errors import HexfaultError
from hexfault.simulator.cli import register


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hexfault.simulator")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING"])
    register(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        return int(args.func(args) or 0)
    except HexfaultError as exc:
        print(f"hexfault {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
