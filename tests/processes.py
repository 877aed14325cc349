"""Child processes of the tests (a helper module, not a test module)."""

from __future__ import annotations

import signal


def default_sigint() -> None:
    """``preexec_fn`` of a child that must stop on SIGINT.

    A job started in the background of a non-interactive shell (a CI script, ``make test &``) ignores
    SIGINT, and Python keeps an inherited ignored SIGINT ignored: the child would never see the signal
    a test sends. This gives it the default, Python's ``KeyboardInterrupt``.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
