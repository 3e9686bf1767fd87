"""``python -m experiments``: the ``ankle`` command line."""

import sys

from experiments.cli import main

sys.exit(main())
