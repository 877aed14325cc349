"""``python -m agents``: the ``flutter-env`` command line."""

import sys

from agents.cli import main

sys.exit(main())
