"""How every ``python -m ...`` command of the project ends: :func:`run_command`.

A command whose output is piped into one that stops reading early
(``python -m coagents.comdp --example | head -3``) gets ``BrokenPipeError``
at its next write, or when the interpreter flushes stdout at exit, and Python
prints a traceback for what is the reader's choice. :func:`run_command` ends
such a command quietly instead, with the status a shell gives a program that
``SIGPIPE`` ended (``yes | head``: 141), and stdout pointed at ``/dev/null``
so that the interpreter's own flush at exit does not raise again (the recipe
of Python's ``signal`` documentation, "Note on SIGPIPE").
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

#: the exit status of a command whose reader closed the pipe (128 + SIGPIPE's 13)
BROKEN_PIPE_STATUS = 141


def run_command(main: Callable[[], object]) -> None:
    """Run a command's ``main()`` and exit with its status (an ``int`` it returns, else
    0), or with :data:`BROKEN_PIPE_STATUS` and no traceback when stdout's reader has gone."""
    try:
        try:
            status = main()
        finally:  # (also when main raises SystemExit: what it printed may still be buffered)
            sys.stdout.flush()  # (inside the try: the last write may be the one that fails)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        raise SystemExit(BROKEN_PIPE_STATUS) from None
    raise SystemExit(status if type(status) is int else 0)  # (a bool or a result: 0)
