"""``python -m hexfault.simulator {simulate,sim} ...``: the same as ``hexfault simulate|sim``."""

import sys

from hexfault.cli import main

sys.exit(main(sys.argv[1:]))
