"""``train.log``: a copy of what a run prints, line by line.

:func:`tee` copies everything written to ``sys.stdout`` and ``sys.stderr``
(and log records of Python's ``logging``) into a file while the block runs,
and still shows it on the console. A progress bar redraws its line with
carriage returns; the file keeps only what a terminal would finally show on
that line, so ``train.log`` holds the bar's last state, not thousands of
redraws. The file is appended to, so a resumed run's log follows the log of
the run's earlier segments.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import IO, Any


class _Lines:
    """Complete lines into ``handle``; a line's carriage returns keep only its last redraw."""

    def __init__(self, handle: IO[str]) -> None:
        self.handle, self.pending = handle, ""

    def feed(self, text: str) -> None:
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            self.handle.write(line.rstrip("\r").rsplit("\r", 1)[-1] + "\n")
        if "\r" in self.pending:  # keep one redraw, not every one since the last newline
            self.pending = self.pending.rsplit("\r", 1)[-1]
        if lines:
            self.handle.flush()

    def close(self) -> None:
        if self.pending:
            self.feed("\n")


class _Tee:
    """Writes to ``stream`` and feeds the log; every other attribute is ``stream``'s."""

    def __init__(self, stream: Any, lines: _Lines) -> None:
        self._stream, self._lines = stream, lines

    def write(self, text: str) -> int:
        self._stream.write(text)
        with suppress(OSError):  # a full disk must not stop the console (the run reports it)
            self._lines.feed(text)
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


class _Records(logging.Handler):
    def __init__(self, lines: _Lines) -> None:
        super().__init__(logging.INFO)
        self.lines = lines

    def emit(self, record: logging.LogRecord) -> None:
        with suppress(Exception):  # logging must never raise
            self.lines.feed(self.format(record) + "\n")


@contextmanager
def tee(path: str | Path, header: str | None = None) -> Iterator[Path]:
    """Copy the console into ``path`` (appended) within the block."""
    path = Path(path)
    with open(path, "a", encoding="utf-8") as handle:
        lines = _Lines(handle)
        if header is not None:
            lines.feed(f"---- {time.strftime('%Y-%m-%d %H:%M:%S')} {header}\n")
        out, err = sys.stdout, sys.stderr
        records = _Records(lines)
        logging.getLogger().addHandler(records)
        sys.stdout, sys.stderr = _Tee(out, lines), _Tee(err, lines)
        try:
            yield path
        finally:
            sys.stdout, sys.stderr = out, err
            logging.getLogger().removeHandler(records)
            with suppress(OSError):
                lines.close()
