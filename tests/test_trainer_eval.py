"""Evaluation on the LIDAR room stepped in C: the Trainer's deep copy of the env.

The trainer makes its evaluation env as a deep copy of the trials' env; the
room's C step holds pointers, so the copy must build a C step of its own
(``BatchedLidarRoom.__setstate__``) and evaluate exactly as a fresh room.
"""

from __future__ import annotations

import threading

import pytest

from coagents.baselines.random_policy import RandomPolicy
from coagents.metrics import read_metrics
from coagents.trainer import Trainer, TrainerSettings, copy_for_eval
from coagents.vector_env import TorchVectorEnv, make_vector_env
from envs import native_room
from tests.trainer_helpers import CounterEnv, FakeLearner

pytestmark = pytest.mark.skipif(native_room.library() is None, reason="no C room step")

VARYING = ("wall_time", "round", "train_episodes", "global_step")


def _room(backend: str):
    env = make_vector_env("LidarRoom-v0", 2, max_episode_steps=60, kwargs={"backend": backend})
    assert env.unwrapped.backend == backend
    return env


def _run(path, env, eval_every: int, eval_env=None):
    """A random policy (greedy mode: its own re-seeded generator) for 4 episodes per trial."""
    policy = RandomPolicy().setup(
        env.single_observation_space, env.single_action_space, batch_size=2, seed=0
    )
    settings = TrainerSettings(
        episodes=4, progress=False, failure_steps=None, primitives_node=None,
        eval_every=eval_every, eval_episodes=2, eval_step_cap=40,
    )  # fmt: skip
    trainer = Trainer(policy, env, path, settings, tensorboard=False, eval_env=eval_env)
    trainer.run()
    evals = read_metrics(path / "eval") if eval_every else []
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(path)], evals


def test_evaluation_runs_on_the_c_stepped_room_as_on_a_fresh_torch_room(tmp_path):
    train, evals = _run(tmp_path / "c", _room("native"), eval_every=2)  # the trainer's copy
    plain, _ = _run(tmp_path / "plain", _room("native"), eval_every=0)
    reference = _run(tmp_path / "torch", _room("torch"), eval_every=2, eval_env=_room("torch"))
    assert train == plain  # evaluating did not touch the training env
    assert train == reference[0]
    strip = [{k: v for k, v in r.items() if k != "wall_time"} for r in evals]
    assert strip == [{k: v for k, v in r.items() if k != "wall_time"} for r in reference[1]]
    # rounds at progress 2 and 4 (the end), 2 episodes x 2 trials each
    assert [r["round"] for r in evals] == [0] * 4 + [1] * 4
    assert [r["train_episodes"] for r in evals] == [2] * 4 + [4] * 4
    for r in evals:
        assert 1 <= r["steps"] <= 40 and r["censored"] == (r["steps"] == 40 and not r["terminated"])
    assert sum(r["censored"] for r in evals) >= 1  # the cap does cut (a random walk is slow)
    # the learner learns nothing and both rounds start from the same states with the same
    # greedy draws: the two rounds are the same episodes
    rounds = [[{k: v for k, v in r.items() if k not in VARYING} for r in evals if r["round"] == i]
              for i in (0, 1)]  # fmt: skip
    assert rounds[0] == rounds[1]


def test_an_env_that_cannot_be_copied_is_refused_before_anything_is_written(tmp_path):
    """The copy is made by a function of its own (a caller can make it before writing its
    run's files), and the Trainer makes it when built, before its run writes anything."""
    raw = CounterEnv([3])
    raw.lock = threading.Lock()  # (cannot be copied)
    env = TorchVectorEnv(raw, "cpu")
    with pytest.raises(TypeError, match="cannot be deep-copied .*pass eval_env="):
        copy_for_eval(env)
    settings = TrainerSettings(eval_every=1, progress=False)
    with pytest.raises(TypeError, match="cannot be deep-copied"):
        Trainer(FakeLearner(1), env, tmp_path / "run", settings, tensorboard=False)
    assert not (tmp_path / "run").exists()
    twin = copy_for_eval(_room("native"))  # the room stepped in C is copied
    assert twin.unwrapped.backend == "native"


def test_the_run_s_evaluation_env_is_made_before_its_files(tmp_path, monkeypatch):
    # (the Trainer is built when training starts, after the run's files are written: an env
    # that cannot be copied for evaluation must fail when the run is prepared)
    from hydra import compose, initialize_config_dir

    from coagents import experiment
    from coagents.config import register_configs
    from coagents.errors import ConfigError
    from tests.helpers import ROOT

    register_configs()
    overrides = ["env=cartpole", "trainer.trials=1", "trainer.episodes=1", "trainer.eval_every=1"]
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    made = experiment.prepare(cfg, tmp_path / "run")
    assert made.eval_env is not None and made.eval_env is not made.env
    made.env.close()

    def refuse(env):
        raise TypeError("trainer.eval_every: the environment cannot be deep-copied (a lock)")

    monkeypatch.setattr(experiment, "copy_for_eval", refuse)
    with pytest.raises(ConfigError, match="cannot be deep-copied"):
        experiment.prepare(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()
