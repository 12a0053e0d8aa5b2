"""User-facing errors and the one place that turns them into a one-line exit.

Library code raises :class:`DflError` (a ``ValueError``) for anything the user
can fix: a bad config key, a malformed topology file, a corrupt image. Entry
points wrap their ``main`` in :func:`run_cli`, which prints the message on one
line to stderr and exits with status 2, without a traceback. Internal
invariants use ``assert`` and keep their tracebacks.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

USER_ERROR_EXIT = 2


class DflError(ValueError):
    """A mistake in user input; the message names the file, key, silo or edge."""


def run_cli(main: Callable[[list[str] | None], int | None], argv: list[str] | None = None) -> None:
    """Run ``main(argv)`` and exit; user errors become one line and exit code 2."""
    try:
        code = main(argv)
    except DflError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code or 0)
