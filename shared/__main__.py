"""``python -m hexfault`` runs the ``hexfault`` command."""

import sys

from hexfault.cli import main

sys.exit(main())
