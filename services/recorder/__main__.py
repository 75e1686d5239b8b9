"""``python -m hexfault.recorder``: the same as ``hexfault recorder``."""

import sys

from hexfault.cli import main

sys.exit(main(["recorder", *sys.argv[1:]]))
