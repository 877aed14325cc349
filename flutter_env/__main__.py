"""``python -m flutter_env``: the model and analysis commands (``flutter-env`` has them all)."""

import sys

from flutter_env.commands import main

sys.exit(main())
