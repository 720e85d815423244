"""Ctrl-C and SIGTERM during training: stop at the next step with a checkpoint.

:class:`StopOnSignal` installs handlers for SIGINT (Ctrl-C) and SIGTERM (what
a cluster sends at its wall-time limit). The first signal asks the trainer to
stop (``Trainer.request_stop(reason)``: it finishes the current step, writes
``checkpoint.pt`` and ``summary.json`` with ``"interrupted": true`` and
returns); ``train.py`` then prints the resume command and exits with
``128 + signal number`` (130 for SIGINT, 143 for SIGTERM), as a shell does
for a process a signal ended. A second signal, or one that arrives before the
trainer exists (while building), stops at once by raising :class:`Interrupted`;
the last periodic checkpoint, if any, is then what a resume starts from.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A signal that stopped the run at once (not at a step boundary)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_code(signum: int) -> int:
    return 128 + int(signum)


class StopOnSignal:
    """A context manager: while it is active, SIGINT/SIGTERM request a stop of the attached trainer.

    Attributes:
        signum: the first signal received (``None``: none).
    """

    def __init__(self) -> None:
        self.trainer: Any = None
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def attach(self, trainer: Any) -> None:
        self.trainer = trainer

    @property
    def reason(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        first = self.signum is None
        self.signum = self.signum or signum
        request = getattr(self.trainer, "request_stop", None)
        if not first or request is None:
            raise Interrupted(signum)
        request(signal.Signals(signum).name)
        print(
            f"\n[train] {signal.Signals(signum).name}: stopping after this step with a checkpoint "
            "(send it again to stop at once)",
            file=sys.stderr,
            flush=True,
        )

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for signum in SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()
