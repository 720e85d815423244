"""Hydra callbacks for ``train.py`` (registered under ``hydra.callbacks`` in conf/config.yaml).

- :class:`RunDirWatch` notes, before Hydra creates a run's directory, which
  part of its path already exists, so that after a config error ``train.py``
  removes exactly the folders made for the run (:func:`created_below`); and
  it creates the directory itself, so an unwritable one is one line, not
  Hydra's traceback (the same for a sweep's directory).
- :class:`SweepReport`: after a sweep, lists its failed jobs and exits
  non-zero when there are any. A job that fails (a config error, divergence,
  any exception) writes ``error.txt`` in its directory and the sweep goes on
  with the other jobs; Hydra itself would report success. Jobs stopped on
  request (``summary.json`` with ``interrupted: true``) are listed as stopped,
  with the command that resumes them, and are not failures. A job refused because its
  directory already holds a run (the sweep run again into the same directory) writes
  ``refused.txt`` there instead of ``error.txt``, and fails this sweep only: the earlier
  run keeps its own status for the tools that read it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from coagents.resume import resume_command
from coagents.run_dir import STOPPED, UNFINISHED, nearest_existing, run_status

#: a sweep job's refusal to run in a directory that already holds a run: written there
#: in place of error.txt, so the earlier run it holds keeps its own status
REFUSED_FILE = "refused.txt"

#: resolved run directory -> the part of it that existed before Hydra created it
_EXISTED: dict[Path, Path] = {}


def created_below(run_dir: str | Path) -> Path:
    """The nearest folder of ``run_dir`` that existed before this run (``run_dir`` if unknown)."""
    path = Path(run_dir).resolve()
    return _EXISTED.get(path, path)


def make_dir(path: Path, key: str) -> None:
    """Create ``path`` as Hydra is about to, but fail with one line instead of a traceback."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(
            f"[train] cannot create {key}={path}: {error.strerror or error} (choose a "
            "writable directory)",
            file=sys.stderr,
        )
        sys.exit(4)


class RunDirWatch(Callback):
    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            path = Path(str(config.hydra.run.dir)).resolve()
        except Exception:  # an unresolvable run dir: Hydra reports it itself
            return
        _EXISTED[path] = nearest_existing(path)
        make_dir(path, "hydra.run.dir")


def job_status(job: Path, since: float | None = None) -> tuple[str, str]:
    """``(status, detail)`` of one job directory: ok, stopped, failed or unfinished
    (:func:`coagents.run_dir.run_status`; a divergence is a failure of the sweep).

    ``since``: the sweep's start (``time.time()``); a :data:`REFUSED_FILE` written
    since then means this sweep's job was refused a directory that holds an earlier
    run (which keeps its own status for every other reader).
    """
    refused = job / REFUSED_FILE
    if since is not None and refused.is_file() and refused.stat().st_mtime >= since:
        lines = refused.read_text(errors="replace").strip().splitlines()
        return "failed", lines[0] if lines else f"(empty {REFUSED_FILE})"
    status = run_status(job)
    if status.complete:
        return "ok", ""
    if status.state == STOPPED:
        return "stopped", ""
    return ("unfinished" if status.state == UNFINISHED else "failed"), status.detail


class SweepReport(Callback):
    def __init__(self) -> None:
        self.sweep_dir: Path | None = None
        self.started: float | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        self.sweep_dir = Path(str(config.hydra.sweep.dir))
        self.started = time.time() - 1.0  # (file times may be rounded to the second)
        make_dir(self.sweep_dir, "hydra.sweep.dir")

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = self.sweep_dir or Path(str(config.hydra.sweep.dir))
        if not sweep_dir.is_dir():
            return
        jobs = sorted(
            (p for p in sweep_dir.iterdir() if p.is_dir() and not p.name.startswith(".")),
            key=lambda p: (len(p.name.split("-")[0]), p.name),
        )
        report = {job: job_status(job, self.started) for job in jobs}
        failed = {j: d for j, (s, d) in report.items() if s in ("failed", "unfinished")}
        stopped = [j for j, (s, _) in report.items() if s == "stopped"]
        for job in stopped:
            print(f"[sweep] stopped: {job.name}; resume: {resume_command(job)}", file=sys.stderr)
        if not failed:
            return
        print(f"[sweep] {len(failed)} of {len(jobs)} jobs failed:", file=sys.stderr)
        for job, detail in failed.items():
            print(f"[sweep]   {job}: {detail}", file=sys.stderr)
        sys.stderr.flush()
        sys.exit(1)
