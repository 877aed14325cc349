"""``python -m flutter_env`` runs the ``flutter-env`` command line."""

import sys

from flutter_env.cli import main

sys.exit(main())
