"""A full or read-only disk: one line naming the file, and nothing already written lost (15.6)."""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import pytest

from coagents.checkpoint import load_checkpoint
from coagents.metrics import read_metrics
from tests.helpers import ROOT, train

#: runs train.py with checkpoint writes failing (errno NAME) from the second one on
RUNNER = """
import errno, os, runpy, sys
import coagents.checkpoint as checkpoint
real, calls = checkpoint.write_bytes_atomic, []
def failing(data, path):
    if str(path).endswith("checkpoint.pt"):
        calls.append(path)
        if len(calls) >= 2:
            raise OSError(errno.{name}, os.strerror(errno.{name}), str(path))
    return real(data, path)
checkpoint.write_bytes_atomic = failing
sys.argv = ["train.py", *sys.argv[1:]]
runpy.run_path({train!r}, run_name="__main__")
"""


ARGS = [
    "env=cartpole", "trainer.trials=2", "trainer.episodes=6", "seed=3",
    "trainer.checkpoint_every=2", "logger.progress=false",
]  # fmt: skip


def run_failing(tmp_path, name: str):
    """train.py whose checkpoint writes fail with errno ``name`` from the second one on."""
    run = tmp_path / "run"
    code = RUNNER.format(name=name, train=str(ROOT / "train.py"))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run(
        [sys.executable, "-c", code, *ARGS, f"hydra.run.dir={run}"], cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    return run, result


@pytest.mark.parametrize(
    ("name", "words"),
    [("ENOSPC", "No space left on device (free some space"), ("EROFS", "read-only")],
)
def test_a_failed_checkpoint_write_is_one_line_naming_the_file(tmp_path, name, words):
    run, result = run_failing(tmp_path, name)
    assert result.returncode == 4, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"[train] cannot write {run / 'checkpoint.pt'}: ") and words in line
    assert f"the last checkpoint is intact: then python train.py trainer.resume={run}" in line


def test_after_a_full_disk_the_last_checkpoint_resumes_as_if_nothing_happened(tmp_path):
    run, result = run_failing(tmp_path, "ENOSPC")
    assert result.returncode == 4
    assert load_checkpoint(run)["trainer"]["episode"].tolist() == [2, 2]  # the first one
    assert not list(run.glob(".checkpoint.pt.*.tmp"))
    train(f"trainer.resume={run}")  # space freed
    whole = tmp_path / "whole"
    train(*ARGS, f"hydra.run.dir={whole}")

    def rows(path):
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(path)]

    assert rows(run) == rows(whole)


def test_the_messages_name_the_errno(tmp_path):
    from train import write_error_hint

    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/x/metrics.jsonl")
    assert "cannot write /x/metrics.jsonl: No space left on device (free some space" in (
        write_error_hint(full, tmp_path)
    )
    assert "no checkpoint was written yet" in write_error_hint(full, tmp_path)
    denied = OSError(errno.EACCES, os.strerror(errno.EACCES), "/x/tb")
    assert "read-only" in write_error_hint(denied, tmp_path)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc (Linux)")
@pytest.mark.parametrize("mode", ["run", "sweep"])
def test_an_uncreatable_output_directory_is_one_line(tmp_path, mode):
    args = ["env=cartpole", "hydra.run.dir=/proc/no/run"]
    if mode == "sweep":
        args = ["-m", "env=cartpole", "seed=0,1", "hydra.sweep.dir=/proc/no/run"]
    result = train(*args, cwd=tmp_path, check=False)
    assert result.returncode == 4
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"[train] cannot create hydra.{mode}.dir=/proc/no/run: ")
