"""``python -m hexfault.recorder``: parse flags, run :func:`hexfault.recorder.main.main`."""

from __future__ import annotations

import sys

from hexfault.cli import setup_logging
from hexfault.errors import HexfaultError
from hexfault.recorder.main import build_parser, config_from_args, main

if __name__ == "__main__":
    parser = build_parser()
    parser.add_argument("--log-level", default="INFO",
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    args = parser.parse_args()
    setup_logging(args.log_level)
    try:
        sys.exit(main(config_from_args(args, parser)))
    except HexfaultError as exc:
        print(f"hexfault recorder: error: {exc}", file=sys.stderr)
        sys.exit(2)
