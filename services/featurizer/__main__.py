"""``python -m hexfault.featurizer``: parse flags, run :func:`hexfault.featurizer.main.main`."""

from __future__ import annotations

import sys

from hexfault.cli import setup_logging
from hexfault.errors import HexfaultError
from hexfault.featurizer.main import build_parser, config_from_args, main
from hexfault.pipeline_cli import LOG_LEVELS

if __name__ == "__main__":
    parser = build_parser()
    parser.add_argument("--log-level", default="INFO", choices=LOG_LEVELS)
    args = parser.parse_args()
    setup_logging(args.log_level)
    try:
        sys.exit(main(config_from_args(args, parser)))
    except HexfaultError as exc:
        print(f"hexfault featurizer: error: {exc}", file=sys.stderr)
        sys.exit(2)
