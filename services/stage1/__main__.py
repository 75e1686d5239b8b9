"""``python -m hexfault.stage1``: the same as ``hexfault stage1``."""

import sys

from hexfault.cli import main

sys.exit(main(["stage1", *sys.argv[1:]]))
