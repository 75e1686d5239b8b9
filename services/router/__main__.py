"""``python -m hexfault.router``: the same as ``hexfault router``."""

import sys

from hexfault.cli import main

sys.exit(main(["router", *sys.argv[1:]]))
