"""The one exception a sub-command raises for a problem the user can fix.

:func:`apest.cli.main` prints it as ``apest COMMAND: message`` on stderr and
exits 2; no traceback.
"""

from __future__ import annotations


class UsageError(Exception):
    """A problem the user can fix (missing file, bad config): one line, exit code 2."""
