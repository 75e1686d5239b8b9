"""``python -m hexfault.featurizer``: the same as ``hexfault featurizer``."""

import sys

from hexfault.cli import main

sys.exit(main(["featurizer", *sys.argv[1:]]))
