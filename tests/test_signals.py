"""Ctrl-C and SIGTERM: a checkpoint, the resume command, a non-zero exit (issue 14.4)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from coagents.checkpoint import load_checkpoint
from coagents.stopping import Interrupted, StopOnSignal, exit_code
from coagents.trainer import Trainer
from tests.helpers import ROOT, train


class StubTrainer:
    def __init__(self):
        self.reasons = []

    def request_stop(self, reason):
        self.reasons.append(reason)


def deliver(signum: int) -> None:
    os.kill(os.getpid(), signum)
    for _ in range(100):  # the handler runs in the main thread at the next bytecode
        time.sleep(0.001)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_first_signal_asks_the_trainer_to_stop_the_second_stops_at_once(signum):
    previous = signal.getsignal(signum)
    trainer = StubTrainer()
    with StopOnSignal() as stopper:
        stopper.attach(trainer)
        deliver(signum)
        assert trainer.reasons == [signal.Signals(signum).name]
        assert stopper.signum == signum and exit_code(signum) == 128 + signum
        with pytest.raises(Interrupted):
            deliver(signum)
    assert signal.getsignal(signum) is previous  # the old handler is back


def test_a_signal_before_the_trainer_exists_stops_at_once():
    with StopOnSignal(), pytest.raises(Interrupted, match="SIGTERM"):
        deliver(signal.SIGTERM)


def test_sigterm_during_training_leaves_a_resumable_run_and_exits_143(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    command = [
        sys.executable, str(ROOT / "train.py"), "env=cartpole", "trainer.episodes=100000",
        "trainer.checkpoint_every=5", "logger.progress=false", f"hydra.run.dir={run}",
    ]  # fmt: skip
    process = subprocess.Popen(
        command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 300
    while not (run / "checkpoint.pt").is_file() and time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        time.sleep(0.1)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 143, err
    assert "Traceback" not in err
    resume = f"python train.py trainer.resume={run}"
    assert resume in out + err
    if hasattr(Trainer, "request_stop"):  # the trainer stops at a step with a checkpoint
        summary = json.loads((run / "summary.json").read_text())
        assert summary["interrupted"] and summary.get("stopped_by") == "SIGTERM"
        assert "[train] stopped (SIGTERM)" in out
    else:  # stopped at once; the last periodic checkpoint is what a resume starts from
        assert "stopped at once by SIGTERM" in err
    done = int(load_checkpoint(run)["trainer"]["episode"].min())
    result = train(*resume.split()[2:], f"trainer.stop_after_episodes={done + 1}")  # as printed
    assert "[train] resuming" in result.stdout
