"""The stock Gymnasium tasks: their shipped settings, and the README's results table (slow).

The fast tests check how the settings are shipped (each stock env config
brings the generic network's settings for its task, and only for the generic
network) and the one network option the settings use that is not a unit's
own (the critic's optimistic initial value).

The slow tests hold the README's stock-task table (docs/stock_tasks.md): each
runs the row's two commands (``+experiment=stock_<task>`` and the same with
``baseline=random``, 8 trials, the preset's seed) and checks the final greedy
evaluation return (mean over 8 trials of 10 episodes each) against a
threshold below what the reported run reached, and the random policy against
a bound above what it reached. The margins are given per row in ``ROWS``; a
fast test checks them against docs/results/stock/results.json.
Run them with ``pytest -m slow tests/test_stock_tasks.py -n 0`` (15 to 20
minutes for all five rows in one process, measured on a shared, busy 2-core
machine; 2 to 8 minutes a row).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hydra import compose, initialize_config_dir

from coagents.config import register_configs
from coagents.generic import GenericNetwork
from tests.helpers import ROOT, train

register_configs()
TASKS = ("cartpole", "acrobot", "mountain_car", "mountain_car_continuous", "pendulum")
SEEDS = {"mountain_car_continuous": 2}  # the reported seed where it is not 1


def composed(*overrides: str):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


@pytest.mark.parametrize("task", TASKS)
def test_each_stock_env_brings_its_settings_for_the_generic_network_only(task):
    tuned = ROOT / "conf" / "env" / "tuned" / f"generic_{task}.yaml"
    cfg = composed(f"env={task}")
    assert cfg.hydra.runtime.choices.network == "generic"
    if tuned.is_file():
        from omegaconf import OmegaConf

        settings = OmegaConf.load(tuned)
        for key in settings:
            assert OmegaConf.select(cfg.network, str(key)) is not None, key
        assert cfg.hydra.runtime.choices["env/tuned@network"] == f"generic_{task}"
    # a command-line value still wins over the env's settings
    assert composed(f"env={task}", "network.order=2").network.order == 2
    # another network gets none of them (there is no paper_cn_<task> file)
    other = composed(f"env={task}", "network=paper_cn")
    assert other.network._target_ == "coagents.network.CoagentNetwork"
    assert "order" not in other.network and "n_features" not in other.network


@pytest.mark.parametrize("task", TASKS)
def test_the_stock_presets_are_the_tables_rows(task):
    cfg = composed(f"+experiment=stock_{task}")
    # tuned on seed 0, reported on a fresh seed (MountainCarContinuous was retuned after
    # seed 1 had reported its first settings, so it reports seed 2)
    assert cfg.name == f"stock_{task}" and cfg.seed == SEEDS.get(task, 1)
    t = cfg.trainer
    assert (t.trials, t.trial_step_cap, t.eval_episodes) == (8, 100_000, 10)
    assert t.eval_every > 0 and t.episodes >= t.trial_step_cap  # the step budget ends a trial
    assert cfg.hydra.runtime.choices.network == "generic" and cfg.get("baseline") is None
    random = composed(f"+experiment=stock_{task}", "baseline=random")
    assert random.baseline._target_ == "coagents.baselines.RandomPolicy"
    assert random.trainer == cfg.trainer and random.seed == cfg.seed


BOX_OBS = spaces.Box(np.float32([-1, -1]), np.float32([1, 1]), dtype=np.float32)
BOX_ACT = spaces.Box(-1.0, 1.0, (1,), np.float32)


def test_the_critic_starts_at_its_optimistic_value_and_its_first_td_error_follows():
    """``critic.init_value = c``: ``v(s) = c`` everywhere at first (all other weights 0),
    so the first TD error is ``r + gamma c - c`` (and ``r - c`` where terminated)."""
    c, gamma = 50.0, 0.9
    net = GenericNetwork(
        n_features=0, critic={"alpha": 0.1, "gamma": gamma, "init_value": c}
    ).setup(BOX_OBS, BOX_ACT, batch_size=2, seed=0)
    critic = net.nodes["critic"]
    obs = torch.tensor([[0.3, -0.2], [-0.9, 0.5]])
    net.act(obs)
    torch.testing.assert_close(critic.value(critic.x_cur), torch.full((2,), c))
    net.act(-obs)
    reward = torch.tensor([-0.5, 2.0])
    terminated = torch.tensor([False, True])
    signals = net.learn(reward, terminated, None)
    expected = torch.tensor([-0.5 + gamma * c - c, 2.0 - c])
    torch.testing.assert_close(signals["critic"].reshape(2).float(), expected)
    # without init_value the critic starts at 0
    plain = GenericNetwork(n_features=0).setup(BOX_OBS, BOX_ACT, batch_size=2)
    assert float(plain.nodes["critic"].weight.abs().sum()) == 0.0


# -- the README's table (slow) ------------------------------------------------------------

#: per task: what the reported runs reached (docs/results/stock/results.json: the
#: learner's and the random policy's final greedy evaluation return, mean and s.e.
#: over 8 trials; seed 1, MountainCarContinuous seed 2), the learner's threshold
#: and the random policy's bound. The margin on either side is
#: max(3 s.e. of that run, 5% of the learner-random gap), rounded outwards:
#: the s.e. covers trial-to-trial spread, the 5% a run whose s.e. is ~0 (every
#: trial at CartPole's 500, every random Acrobot episode at its 500-step limit).
ROWS: dict[str, dict] = {
    # reached 500 +- 0 / random 23.1 +- 1.1; margin 24 (5% of 477)
    "cartpole": dict(reached=500.0, threshold=475.0, random=23.06, random_below=50.0),
    # reached -115.7 +- 9.4 / random -500 +- 0; margin 28 (3 s.e.; 5% of 384 is 19)
    "acrobot": dict(reached=-115.69, threshold=-145.0, random=-500.0, random_below=-480.0),
    # reached -151.9 +- 8.0 / random -200 +- 0; margin 24 (3 s.e.; 5% of 48 is 2.4)
    "mountain_car": dict(reached=-151.93, threshold=-176.0, random=-200.0, random_below=-195.0),
    # reached 94.4 +- 0.07 / random -33.4 +- 0.09; margin 6.4 (5% of 128; 3 s.e. is
    # 0.2): one trial in eight that learns to stand still (return ~0) fails the row
    "mountain_car_continuous": dict(
        reached=94.38, threshold=87.0, random=-33.43, random_below=-25.0
    ),
    # reached -250.9 +- 23.3 / random -1224.4 +- 43.3; margin 70 (3 s.e.; 5% of 974 is
    # 49) below, 130 (3 s.e.) above the random policy
    "pendulum": dict(reached=-250.88, threshold=-325.0, random=-1224.4, random_below=-1090.0),
}
RESULTS = ROOT / "docs" / "results" / "stock" / "results.json"
ENV_IDS = {
    "cartpole": "CartPole-v1",
    "acrobot": "Acrobot-v1",
    "mountain_car": "MountainCar-v0",
    "mountain_car_continuous": "MountainCarContinuous-v0",
    "pendulum": "Pendulum-v1",
}


@pytest.mark.parametrize("task", TASKS)
def test_each_rows_margins_are_as_stated_against_the_reported_runs(task):
    """ROWS quotes the shipped results.json, and its threshold and bound sit at least
    max(3 s.e., 5% of the learner-random gap) away from what the reported runs reached."""
    row, got = ROWS[task], json.loads(RESULTS.read_text())[ENV_IDS[task]]
    learner, random = got["learner"], got["random"]
    assert learner["seed"] == random["seed"] == SEEDS.get(task, 1) and learner["trials"] == 8
    assert row["reached"] == pytest.approx(learner["mean"], abs=0.01)
    assert row["random"] == pytest.approx(random["mean"], abs=0.01)
    gap = learner["mean"] - random["mean"]
    assert learner["mean"] - row["threshold"] >= max(3 * learner["sem"], 0.05 * gap) - 0.5
    assert row["random_below"] - random["mean"] >= max(3 * random["sem"], 0.05 * gap) - 0.5
    assert row["threshold"] > row["random_below"]


def final_eval(run) -> dict:
    return json.loads((run / "summary.json").read_text())["final_eval"]


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(ROWS))
def test_the_stock_task_row_holds(task, tmp_path):
    """The row's two commands, as docs/stock_tasks.md gives them (quiet, no TensorBoard)."""
    row = ROWS[task]
    quiet = ("logger.progress=false", "logger.tensorboard=false")
    learner, random = tmp_path / "learner", tmp_path / "random"
    train(f"+experiment=stock_{task}", *quiet, f"hydra.run.dir={learner}", timeout=1800)
    train(f"+experiment=stock_{task}", "baseline=random", *quiet, f"hydra.run.dir={random}")
    got, rnd = final_eval(learner), final_eval(random)
    assert got["return_mean"] >= row["threshold"], (task, got, row)
    assert rnd["return_mean"] <= row["random_below"], (task, rnd, row)
