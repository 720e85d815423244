"""The per-episode metrics table: one JSON object per line in ``metrics.jsonl``.

Each row is one finished episode of one trial. Rows are appended as episodes
end; a reader ignores a last line cut short by a crash, and a resumed run
first truncates the file to the length recorded in its checkpoint, so a
resumed run's table equals an uninterrupted run's.

Columns (always): ``trial``, ``episode`` (0-based, per trial), ``steps``,
``return`` (undiscounted), ``terminated`` (reached a terminal state, as
opposed to being cut by a time limit or stopped), ``censored`` (the episode
was still in progress when its trial was stopped by the failure rule or its
step cap: ``steps`` and ``return`` are lower bounds), ``global_step`` (batch
steps so far, the x-axis of every plot), ``wall_time`` (seconds since the run
started). The task hook adds its own columns (:mod:`coagents.task`; the LIDAR
rooms: ``speed``, the commanded speed, ``moved_speed``, the speed actually
moved, and ``straight_steps``; see :mod:`envs.task`). Each learning signal
adds ``td_abs/<node>`` (mean absolute TD error over the episode's steps).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path

from coagents.errors import CheckpointError, RunDirError

METRICS_NAME = "metrics.jsonl"


def check_resume_offset(run_dir: str | Path, offset: int) -> Path:
    """Check that ``run_dir``'s table can be cut back to ``offset`` bytes; returns its path.

    The offset a checkpoint records must lie within the table and at the end
    of a row: a larger one means the checkpoint is not this table's (a
    checkpoint from a longer run would otherwise pad the table with NUL bytes).

    Raises:
        RunDirError: the table is missing.
        CheckpointError: the offset is beyond the table or inside a row.
    """
    path = Path(run_dir) / METRICS_NAME
    if not path.is_file():
        raise RunDirError(
            f"{path} is missing: the run's metrics table is gone, so the run cannot be resumed "
            "exactly (its checkpoint records rows that no longer exist)"
        )
    size = path.stat().st_size
    if not 0 <= offset <= size:
        raise CheckpointError(
            f"the checkpoint records {offset} bytes of {path}, but the table has {size}: the "
            "checkpoint is not this table's; it cannot be resumed"
        )
    if offset:
        with open(path, "rb") as handle:
            handle.seek(offset - 1)
            if handle.read(1) != b"\n":
                raise CheckpointError(
                    f"the checkpoint records {offset} bytes of {path}, which ends inside a row: "
                    "the checkpoint is not this table's; it cannot be resumed"
                )
    return path


class MetricsTable:
    """Appends rows to ``run_dir/metrics.jsonl``.

    Args:
        run_dir: the run directory.
        resume_offset: on resume, the byte length the table had at the
            checkpoint; the file is truncated to it first (``None``: start a
            new table, replacing any old one). It is checked first
            (:func:`check_resume_offset`), so a wrong offset changes nothing.
    """

    def __init__(self, run_dir: str | Path, resume_offset: int | None = None) -> None:
        self.path = Path(run_dir) / METRICS_NAME
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_offset is None:
            self._file = open(self.path, "w")  # noqa: SIM115  (kept open for the run)
        else:
            check_resume_offset(self.path.parent, resume_offset)
            self._file = open(self.path, "r+")  # noqa: SIM115
            self._file.truncate(resume_offset)
            self._file.seek(resume_offset)

    def append(self, rows: Iterable[dict]) -> None:
        for row in rows:
            self._file.write(json.dumps(_finite(row)) + "\n")

    def offset(self) -> int:
        """The table's length in bytes after everything appended so far."""
        self._file.flush()
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def _finite(row: dict) -> dict:
    """JSON has no NaN/inf: write them as null."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
    }


def read_metrics(path: str | Path) -> list[dict]:
    """Rows of a table (``path`` is the file or its run directory).

    A last line without its newline (a crash mid-write) is ignored.

    Raises:
        FileNotFoundError: there is no table.
        RunDirError: a line is not a JSON object (a damaged or foreign file),
            naming the file and the line.
    """
    path = Path(path)
    if path.is_dir():
        path = path / METRICS_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no metrics table at {path}")
    rows = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, 1):
            if not line.endswith("\n"):
                break
            try:
                row = json.loads(line)
            except ValueError:
                row = None
            if not isinstance(row, dict):
                raise RunDirError(
                    f"{path}, line {number}: not a metrics row (a JSON object per line): "
                    f"{line.strip()[:40]!r}; the table is damaged or not a metrics table"
                )
            rows.append(row)
    return rows
