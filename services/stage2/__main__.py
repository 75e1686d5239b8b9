"""``python -m hexfault.stage2``: the same as ``hexfault stage2``."""

import sys

from hexfault.cli import main

sys.exit(main(["stage2", *sys.argv[1:]]))
