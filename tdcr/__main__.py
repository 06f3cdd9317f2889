"""``python -m tdcr``: the command line (the same as the ``tdcr`` script)."""

import sys

from tdcr.experiments.cli import main

sys.exit(main())
