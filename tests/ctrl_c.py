"""Ctrl-C for a command under test, as a terminal delivers it.

A terminal's Ctrl-C goes to a foreground job, whose SIGINT is at its default. A shell
without job control starts a background job (``make test &``, a CI runner's script)
with SIGINT ignored, every child inherits that, and Python then installs no
KeyboardInterrupt handler: the test's Ctrl-C would do nothing. The tests that send
SIGINT start their command with :func:`default_sigint` as ``preexec_fn``.
"""

from __future__ import annotations

import signal


def default_sigint() -> None:
    """In the child, before it runs the command: SIGINT at its default."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
