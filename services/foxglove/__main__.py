"""``python -m hexfault.foxglove``: the same as ``hexfault foxglove``."""

import sys

from hexfault.cli import main

sys.exit(main(["foxglove", *sys.argv[1:]]))
