"""The uniformly random policy (``baseline=random``): uniform, protocol-abiding, evaluable."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from coagents.baselines import RandomPolicy
from coagents.safe_instantiate import AllowList, project_targets, safe_instantiate
from coagents.vector_env import TorchVectorEnv
from tests.helpers import ROOT, train

OBS = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
B = 4


def policy(action_space, seed=0, batch_size=B):
    return RandomPolicy().setup(OBS, action_space, batch_size=batch_size, seed=seed)


def draws(p, n):
    obs = torch.zeros(p.batch_size, 3)
    return torch.stack([p.act(obs) for _ in range(n)])  # [n, B, ...]


def test_discrete_actions_are_uniform_indices_whatever_the_start():
    # (indices from 0, as every learner's: the vector env adds start; the policy once added
    # it too, so the env got start twice)
    a = draws(policy(spaces.Discrete(3, start=-1)), 3000)  # 12000 draws
    assert a.shape == (3000, B) and a.dtype == torch.long
    counts = torch.bincount(a.flatten(), minlength=3).double()
    assert set(a.unique().tolist()) == {0, 1, 2}
    # each count is Binomial(12000, 1/3): sd 52; 5 sd is 258
    assert (counts - 4000).abs().max() < 258, counts


def test_box_actions_are_uniform_inside_the_bounds():
    space = spaces.Box(np.float32([-2, 0]), np.float32([2, 10]), dtype=np.float32)
    a = draws(policy(space), 2500)  # [2500, B, 2]
    assert a.shape == (2500, B, 2) and a.dtype == torch.float32
    assert (a[..., 0] >= -2).all() and (a[..., 0] < 2).all()
    assert (a[..., 1] >= 0).all() and (a[..., 1] < 10).all()
    # U[low, high]: mean (low+high)/2, sd (high-low)/sqrt(12); the mean of 10000 draws has
    # sd (high-low)/sqrt(12)/100, and 5 of those is 0.058 (dim 0) and 0.144 (dim 1)
    mean = a.reshape(-1, 2).mean(0)
    assert abs(float(mean[0])) < 0.058 and abs(float(mean[1]) - 5.0) < 0.144
    var = a.reshape(-1, 2).var(0)
    assert torch.allclose(var, torch.tensor([16 / 12, 100 / 12]), rtol=0.05)


def test_multibinary_and_multidiscrete_entries_are_uniform():
    bits = draws(policy(spaces.MultiBinary([2, 3])), 2000)
    assert bits.shape == (2000, B, 2, 3) and set(bits.unique().tolist()) == {0, 1}
    # the mean of 48000 fair bits: sd 0.0023, 5 sd 0.0115
    assert abs(bits.double().mean().item() - 0.5) < 0.0115
    md = draws(policy(spaces.MultiDiscrete([2, 5], start=[1, -2])), 5000)  # [5000, B, 2]
    assert md.shape == (5000, B, 2)  # (indices: the vector env adds start)
    assert set(md[..., 0].unique().tolist()) == {0, 1}
    assert set(md[..., 1].unique().tolist()) == {0, 1, 2, 3, 4}
    counts = torch.bincount(md[..., 1].flatten(), minlength=5).double()
    # Binomial(20000, 1/5): sd 57, 5 sd 283
    assert (counts - 4000).abs().max() < 283, counts


def test_integer_box_actions_are_uniform_on_the_integers_of_the_bounds():
    space = spaces.Box(np.array([-1, 0]), np.array([1, 3]), dtype=np.int64)
    a = draws(policy(space), 3000)  # [3000, B, 2]
    assert a.dtype == torch.long
    assert set(a[..., 0].unique().tolist()) == {-1, 0, 1}
    assert set(a[..., 1].unique().tolist()) == {0, 1, 2, 3}
    counts = torch.bincount(a[..., 1].flatten(), minlength=4).double()
    # Binomial(12000, 1/4): sd 47, 5 sd 237
    assert (counts - 3000).abs().max() < 237, counts


class _Checked(gym.Env):
    """An env that asserts every action is in its action space."""

    observation_space = spaces.Box(-1.0, 1.0, (3,))

    def __init__(self, space):
        self.action_space = space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        assert self.action_space.contains(action), (action, self.action_space)
        return np.zeros(3, np.float32), 0.0, False, False, {}


gym.register("coagents-test/Checked-v0", entry_point=_Checked)


@pytest.mark.parametrize(
    "space",
    [
        spaces.Discrete(3, start=-1),
        spaces.MultiDiscrete([2, 5], start=[1, -2]),
        spaces.Box(np.array([-1, 0]), np.array([1, 3]), dtype=np.int32),
        spaces.Box(2**24 + 1, 2**24 + 3, (1,), dtype=np.int64),  # (float32 bounds: 2^24 + 2)
        spaces.Box(-0.1, 0.1, (2,), dtype=np.float64),  # (float32 -0.1 lies below -0.1)
    ],
    ids=["discrete", "multidiscrete", "integer-box", "large-integer-box", "float64-box"],
)
def test_the_env_gets_valid_actions_of_spaces_with_a_start_or_integers(space):
    vec = gym.make_vec("coagents-test/Checked-v0", 2, vectorization_mode="sync", space=space,
                       vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})  # fmt: skip
    env = TorchVectorEnv(vec, torch.device("cpu"))
    p = RandomPolicy().setup(env.single_observation_space, space, batch_size=2, seed=0)
    obs = env.reset(seed=0)
    for _ in range(300):
        env.step(p.act(obs))
    env.close()


def test_replicas_draw_independently_and_the_seed_fixes_the_stream():
    a = draws(policy(spaces.Discrete(2), seed=3), 200)
    assert not torch.equal(a[:, 0], a[:, 1])  # two trials: not the same sequence
    assert torch.equal(a, draws(policy(spaces.Discrete(2), seed=3), 200))
    assert not torch.equal(a, draws(policy(spaces.Discrete(2), seed=4), 200))


def test_spaces_without_a_uniform_distribution_are_refused_by_name():
    with pytest.raises(ValueError, match="finite bounds"):
        policy(spaces.Box(-np.inf, np.inf, (1,)))
    with pytest.raises(TypeError, match="supports Discrete, MultiBinary"):
        policy(spaces.Tuple((spaces.Discrete(2), spaces.Discrete(2))))
    with pytest.raises(ValueError, match="batch_size"):
        policy(spaces.Discrete(2), batch_size=0)
    with pytest.raises(RuntimeError, match="not set up"):
        RandomPolicy().act(torch.zeros(1, 3))
    with pytest.raises(ValueError, match="batch size 2"):
        policy(spaces.Discrete(2)).act(torch.zeros(2, 3))


def test_learn_changes_nothing_and_greedy_mode_refuses_to_learn():
    p = policy(spaces.Discrete(2))
    p.act(torch.zeros(B, 3))
    out = p.learn(torch.ones(B), torch.zeros(B, dtype=torch.bool), None)
    assert out == {}
    assert list(p.parameters()) == []
    p.eval()
    assert not p.training
    with pytest.raises(RuntimeError, match="greedy"):
        p.learn(torch.ones(B), torch.zeros(B, dtype=torch.bool), None)
    assert p.train() is p and p.training


def test_evaluation_draws_uniformly_repeats_each_round_and_leaves_training_alone():
    space = spaces.Discrete(4)
    plain = draws(policy(space), 100)
    p = policy(space)
    first = draws(p, 50)
    p.eval()
    round_1 = draws(p, 300)
    p.train()
    p.eval()
    round_2 = draws(p, 300)
    p.train()
    second = draws(p, 50)
    # training continues exactly as if no evaluation had happened
    assert torch.equal(torch.cat([first, second]), plain)
    # every evaluation round sees the same actions (common random numbers) ...
    assert torch.equal(round_1, round_2)
    # ... which are uniform too (1200 draws over 4: sd 15, 5 sd 75), not "always action 0"
    counts = torch.bincount(round_1.flatten(), minlength=4).double()
    assert (counts - 300).abs().max() < 75, counts
    assert not torch.equal(round_1[:50], plain[:50])


def test_a_checkpoint_resumes_the_same_draws():
    p = policy(spaces.Discrete(3))
    draws(p, 10)
    state = {k: v for k, v in p.state_dict().items()}
    expected = draws(p, 20)
    q = policy(spaces.Discrete(3), seed=99)
    q.load_state_dict(state)
    assert torch.equal(draws(q, 20), expected)


def test_the_config_builds_only_the_allowed_class():
    assert project_targets()["coagents.baselines.RandomPolicy"] is RandomPolicy
    assert project_targets()["coagents.baselines.random_policy.RandomPolicy"] is RandomPolicy
    cfg = {"_target_": "coagents.baselines.RandomPolicy"}
    assert isinstance(safe_instantiate(cfg, "baseline", AllowList()), RandomPolicy)
    text = (ROOT / "conf" / "baseline" / "random.yaml").read_text()
    assert "_target_: coagents.baselines.RandomPolicy" in text


def test_baseline_random_runs_through_train_py_with_evaluation(tmp_path):
    """Through the same trainer and evaluation code as every learner (CartPole-v1).

    A uniformly random policy balances CartPole for about 22 steps on average
    (episode lengths have sd ~12); 4 trials x 10 evaluation episodes give a mean
    with sd ~2, so [14, 30] is a 4-sd band around 22.
    """
    run = tmp_path / "run"
    train(
        "env=cartpole", "baseline=random", "trainer.trials=4", "trainer.episodes=100000",
        "trainer.trial_step_cap=400", "trainer.eval_every=5", "trainer.eval_episodes=10",
        "logger.progress=false", f"hydra.run.dir={run}",
    )  # fmt: skip
    summary = json.loads((run / "summary.json").read_text())
    assert summary["step_capped_trials"] == [0, 1, 2, 3]
    final = summary["final_eval"]
    assert 14 < final["return_mean"] < 30, final
    rows = [json.loads(line) for line in (run / "eval" / "metrics.jsonl").open()]
    rounds = sorted({r["round"] for r in rows})
    assert len(rounds) >= 2
    # the same actions in every round on the same fixed-seed evaluation env: the same returns
    by_round = [[r["return"] for r in rows if r["round"] == k] for k in rounds]
    assert by_round[0] == by_round[-1]
    assert (run / "metrics.jsonl").stat().st_size > 0
