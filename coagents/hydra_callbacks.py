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
  with the command that resumes them, and are not failures.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from coagents.resume import resume_command
from coagents.run_dir import nearest_existing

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


def job_status(job: Path) -> tuple[str, str]:
    """``(status, detail)`` of one job directory: ok, stopped, failed or unfinished."""
    error = job / "error.txt"
    if error.is_file():
        lines = error.read_text(errors="replace").strip().splitlines()
        return "failed", lines[0] if lines else "(empty error.txt)"
    summary = job / "summary.json"
    if summary.is_file():
        try:
            interrupted = json.loads(summary.read_text()).get("interrupted", False)
        except ValueError:
            return "failed", "summary.json is not JSON"
        return ("stopped", "") if interrupted else ("ok", "")
    return "unfinished", "no summary.json and no error.txt (killed?)"


class SweepReport(Callback):
    def __init__(self) -> None:
        self.sweep_dir: Path | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        self.sweep_dir = Path(str(config.hydra.sweep.dir))
        make_dir(self.sweep_dir, "hydra.sweep.dir")

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = self.sweep_dir or Path(str(config.hydra.sweep.dir))
        if not sweep_dir.is_dir():
            return
        jobs = sorted(
            (p for p in sweep_dir.iterdir() if p.is_dir() and not p.name.startswith(".")),
            key=lambda p: (len(p.name.split("-")[0]), p.name),
        )
        report = {job: job_status(job) for job in jobs}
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
