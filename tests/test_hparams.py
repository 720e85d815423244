"""TensorBoard HParams ``hparams/final_*``: the rows of each trial's last 10% of episodes.

Counter envs of known lengths (trial 0's episodes take 2 steps, trial 1's 5;
reward 1 per step; ``x`` is the step count, so an episode of ``L`` steps has
``x_sum = L (L + 1) / 2`` and a mean ``x`` of ``(L + 1) / 2``) give the final
metrics by hand: with 20 episodes the window is episodes 18 and 19 of both
trials, so the mean length is (2 + 2 + 5 + 5) / 4 = 3.5, the mean ``x``
(1.5 + 1.5 + 3 + 3) / 4 = 2.25 and the mean ``x_sum`` (3 + 3 + 15 + 15) / 4 = 9.
Trial 0 finishes long before trial 1 (the rows that a buffer of the last
``trials * window`` rows lost), and runs stopped inside the window and
resumed must give the same figures.
"""

from __future__ import annotations

import json

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from coagents.checkpoint import CHECKPOINT_NAME, read_checkpoint, save_atomic
from coagents.trainer import Trainer, TrainerSettings
from coagents.vector_env import TorchVectorEnv
from tests.trainer_helpers import CounterEnv, CounterHook, FakeLearner, XInfo

EXPECTED = {
    "hparams/final_episode_steps": 3.5,
    "hparams/final_return": 3.5,
    "hparams/final_x": 2.25,
    "hparams/final_x_sum": 9.0,
    "hparams/final_start": 100.0,  # (the count at each episode's start, plus 100)
}


def _trainer(path, lengths=(2, 5), **settings):
    raw = CounterEnv(list(lengths))
    env = TorchVectorEnv(XInfo(raw), "cpu")
    settings = TrainerSettings(episodes=20, progress=False, failure_steps=None, **settings)
    return Trainer(FakeLearner(len(lengths)), env, path, settings, task=CounterHook(raw))


def _logged(path) -> dict[str, float]:
    """The ``hparams/*`` scalars of a run's TensorBoard events."""
    acc = EventAccumulator(str(path / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = [t for t in acc.Tags()["scalars"] if t.startswith("hparams/")]
    return {t: [e.value for e in acc.Scalars(t)][-1] for t in tags}


def test_final_metrics_keep_every_trials_last_rows_when_trials_finish_apart(tmp_path):
    trainer = _trainer(tmp_path)
    trainer.run(hparams={"seed": 0})
    assert trainer._final_metrics() == EXPECTED
    assert _logged(tmp_path) == pytest.approx(EXPECTED)
    # the same rows in the other finishing order (trial 1 first): the same figures
    other = _trainer(tmp_path / "swapped", lengths=(5, 2))
    other.run(hparams={"seed": 0})
    assert other._final_metrics() == EXPECTED


def test_final_metrics_pool_the_rows_of_trials_that_stopped_early(tmp_path):
    """A failed trial has fewer rows in the window: every row counts once (pooled mean)."""
    # trial 1 never ends an episode: it fails at 7 steps, in its first episode (a censored
    # row of episode 0, outside the window); trial 0's episodes 18 and 19 are the window
    trainer = _trainer(tmp_path, lengths=(3, 0))
    trainer.settings.failure_steps = 7
    trainer.run(hparams={"seed": 0})
    assert trainer._final_metrics()["hparams/final_episode_steps"] == 3.0
    assert trainer._final_metrics()["hparams/final_x_sum"] == 6.0


@pytest.mark.parametrize("stop", [18, 19])
def test_final_metrics_of_a_stopped_and_resumed_run_equal_an_uninterrupted_ones(tmp_path, stop):
    whole = _trainer(tmp_path / "whole")
    whole.run(hparams={"seed": 0})
    _trainer(tmp_path / "part", stop_after_episodes=stop).run(hparams={"seed": 0})
    resumed = _trainer(tmp_path / "part")
    resumed.run(resume=True, hparams={"seed": 0})
    assert resumed._final_metrics() == whole._final_metrics() == EXPECTED
    assert _logged(tmp_path / "part") == _logged(tmp_path / "whole")


def test_a_checkpoint_without_the_kept_rows_reads_them_from_the_table(tmp_path):
    """A checkpoint written before the rows were kept in it: they come from metrics.jsonl
    (its rows up to the checkpoint's length; later rows, as a killed run leaves, ignored)."""
    _trainer(tmp_path, stop_after_episodes=19).run()
    path = tmp_path / CHECKPOINT_NAME
    state = read_checkpoint(path)["state"]
    assert state["trainer"]["final_rows"]["index"].tolist() == [[0, 18], [0, 19], [1, 18]]
    del state["trainer"]["final_rows"]
    save_atomic(state, path)
    table = tmp_path / "metrics.jsonl"
    last = json.loads(table.read_text().splitlines()[-1])
    assert (last["trial"], last["episode"], last["steps"]) == (1, 18, 5)
    with open(table, "a") as handle:  # the same row, changed, past the checkpoint
        handle.write(json.dumps({**last, "steps": 50}) + "\n")
    resumed = _trainer(tmp_path)
    resumed.run(resume=True)
    assert resumed._final_metrics() == EXPECTED


def test_a_run_of_fewer_than_ten_episodes_summarises_its_last_episode(tmp_path):
    """With 3 episodes the last 10% is less than one episode: the window is each trial's
    last episode (episode 2), whose figures are those of every episode here, so the same
    EXPECTED as with 20 episodes (lengths 2 and 5: mean length 3.5), never NaN."""
    trainer = _trainer(tmp_path)
    trainer.settings.episodes = 3
    trainer.run(hparams={"seed": 0})
    assert trainer._final_first() == 2
    assert trainer._final_metrics() == EXPECTED
