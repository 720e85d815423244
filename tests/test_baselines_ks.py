"""Kohl & Stone's policy gradient (coagents/baselines/ks.py): rule, guards, learning, state."""

from __future__ import annotations

import math

import pytest
import torch
from gymnasium import spaces

from coagents.baselines import KohlStone, ks_step
from tests.toy_envs import ShortCorridor, run

torch.set_num_threads(1)

CONST = spaces.Box(0.0, 1.0, (1,))
LIDAR = spaces.Box(0.0, math.sqrt(200.0), (20,))


def stats(groups: list[list[list[float]]]) -> tuple[torch.Tensor, torch.Tensor]:
    """``groups[n][g]``: the scores of dimension n's group g (-, 0, +) -> sums, counts [3, N]."""
    sums = torch.tensor([[sum(g) for g in dim] for dim in groups], dtype=torch.float64).T
    counts = torch.tensor([[len(g) for g in dim] for dim in groups], dtype=torch.int32).T
    return sums, counts


def test_step_rule_hand_computed():
    sums, counts = stats(
        [
            [[1.0, 1.0], [2.0], [3.0]],  # S- 1, S0 2, S+ 3: A = 2
            [[1.0], [5.0], [3.0]],  # S0 strictly best: A = 0
            [[4.0], [4.0], [1.0]],  # S0 ties S-: not strictly best, A = 1 - 4 = -3
            [[4.0], [0.0], [-1.0, 1.0]],  # S0 lowest: A = 0 - 4 = -4
        ]
    )
    step, applied = ks_step(sums, counts, eta=0.5)
    a = torch.tensor([2.0, 0.0, -3.0, -4.0], dtype=torch.float64)
    torch.testing.assert_close(step, 0.5 * a / math.sqrt(4 + 9 + 16))
    assert bool(applied)
    assert torch.linalg.vector_norm(step).item() == pytest.approx(0.5)


def test_empty_groups_and_zero_steps_are_skipped():
    sums, counts = stats(
        [
            [[1.0], [], [3.0]],  # empty 0 group
            [[], [1.0], [3.0]],  # empty - group: always skipped
            [[2.0], [1.0], []],  # empty + group: always skipped
        ]
    )
    step, applied = ks_step(sums, counts, eta=1.0)
    assert step.tolist() == [0.0, 0.0, 0.0] and not bool(applied)
    step, applied = ks_step(sums, counts, eta=1.0, empty_zero_group="difference")
    assert step.tolist() == [1.0, 0.0, 0.0] and bool(applied)  # (3 - 1) normalised
    # A = 0 everywhere although every group is filled: the step is skipped, never NaN
    sums, counts = stats([[[1.0], [2.0], [1.0]], [[0.0], [0.0], [0.0]]])
    step, applied = ks_step(sums, counts, eta=1.0)
    assert step.tolist() == [0.0, 0.0] and not bool(applied)
    # batched: each replica is normalised on its own
    other, _ = stats([[[0.0], [0.0], [2.0]], [[0.0], [0.0], [2.0]]])  # A = (2, 2)
    step, applied = ks_step(torch.stack([sums, other]), counts.expand(2, 3, 2), eta=2.0)
    assert applied.tolist() == [False, True]
    torch.testing.assert_close(step[1], torch.tensor([2.0, 2.0], dtype=torch.float64) / 2**0.5)


def one_step_episode(learner, score: float, signs: list[int]) -> None:
    """Feed the learner a one-step episode scoring ``score`` under the given signs."""
    obs = torch.ones(learner.batch_size, 1)
    learner.signs.copy_(torch.tensor([signs], dtype=torch.int8))
    learner.act(obs)
    learner.learn(torch.tensor([score]), torch.tensor([True]), None)


def test_learner_statistics_and_step_hand_computed():
    learner = KohlStone(basis="polynomial:0", t=3, eta=0.5, epsilon=0.1)
    learner.setup(CONST, spaces.MultiBinary(2), batch_size=1)
    learner.act(torch.ones(1, 1))
    one_step_episode(learner, 3.0, [1, -1])
    one_step_episode(learner, 1.0, [0, 1])
    # groups (-, 0, +): dimension 0 has scores (-, 1, 3); dimension 1 has (3, -, 1)
    assert learner.group_sum[0].tolist() == [[0.0, 3.0], [1.0, 0.0], [3.0, 1.0]]
    assert learner.group_count[0].tolist() == [[0, 1], [1, 0], [1, 1]]
    assert learner.evaluated.item() == 2 and learner.iterations.item() == 0
    assert learner.policy.weight.abs().sum() == 0
    one_step_episode(learner, 2.0, [-1, 0])
    # dim 0: S+ 3, S0 1, S- 2 -> A = 1; dim 1: S- 3, S0 2, S+ 1 -> A = 1 - 3 = -2
    expected = torch.tensor([1.0, -2.0]) * 0.5 / math.sqrt(5.0)
    torch.testing.assert_close(learner.policy.weight.flatten(), expected)
    assert learner.iterations.item() == 1 and learner.evaluated.item() == 0
    assert learner.group_count.sum() == 0 and learner.group_sum.abs().sum() == 0


@pytest.mark.parametrize(
    ("score", "expected"),
    [("return", 7.0), ("discounted_return", 1.0 + 0.5 * 2.0 + 0.25 * 4.0), ("neg_steps", -3.0)],
)
def test_episode_scores(score, expected):
    learner = KohlStone(basis="polynomial:0", t=100, score=score, gamma=0.5, episodes_per_policy=2)
    learner.setup(CONST, spaces.MultiBinary(1), batch_size=1)
    learner.act(torch.ones(1, 1))
    learner.signs.fill_(1)
    for episode in range(2):
        for step, reward in enumerate([1.0, 2.0, 4.0]):
            learner.act(torch.ones(1, 1))
            done = step == 2
            learner.learn(torch.tensor([reward]), torch.tensor([done]), None)
            if episode == 0:
                # the first episode is held until its policy's second one is scored
                assert learner.group_count.sum() == 0
    # the policy's score is the mean over its two identical episodes, in the + group
    assert learner.group_sum[0, 2, 0].item() == pytest.approx(expected)
    assert learner.group_count[0, :, 0].tolist() == [0, 0, 1]


def test_t_of_one_never_steps_with_the_default_guard():
    learner = KohlStone(basis="polynomial:0", t=1).setup(CONST, spaces.MultiBinary(3), batch_size=2)
    env = OneStepBandit(2, torch.tensor([1.0, -1.0, 0.5]))
    run(learner, env, 20)
    assert learner.iterations.tolist() == [0, 0]
    assert learner.skipped.tolist() == [20, 20]
    assert learner.policy.weight.abs().sum() == 0


class OneStepBandit:
    """One-step episodes on a constant observation; reward ``c . a`` for actuator pattern ``a``."""

    observation_space = CONST

    def __init__(self, batch: int, c: torch.Tensor):
        self.batch, self.c = batch, c
        self.action_space = spaces.MultiBinary(len(c))

    def reset(self):
        return torch.ones(self.batch, 1)

    def step(self, action):
        reward = action.float() @ self.c
        return torch.ones(self.batch, 1), reward, torch.ones(self.batch, dtype=torch.bool)


def test_learns_a_bandit():
    """E[r] = c . p rises from 0 (p = 1/2) towards its optimum 1.5 (p -> 1 where c > 0, else 0).

    Over seeds 0-7 (16 replicas each) the mean after 2000 episodes was 1.35-1.39 and the
    worst replica 1.04; the margins (mean > 1.2, each > 0.7) make a failure by chance
    very unlikely (the seed is fixed anyway).
    """
    c = torch.tensor([1.0, -1.0, 0.5, -0.5])
    env = OneStepBandit(16, c)
    learner = KohlStone(basis="polynomial:0", t=20, eta=0.3, epsilon=0.5)
    learner.setup(env.observation_space, env.action_space, batch_size=16, seed=0)
    run(learner, env, 2000)
    expected = torch.sigmoid(learner.policy.weight[..., 0]) @ c
    assert expected.mean() > 1.2 and expected.min() > 0.7
    assert (learner.iterations >= 90).all()  # 100 iterations of 20 episodes, few skipped


def test_approaches_the_optimum_of_a_quadratic():
    """The rule alone on J(theta) = -|theta - theta*|^2 (exact scores): within ~eta of theta*."""
    g = torch.Generator().manual_seed(0)
    B, N, t, eps, eta = 8, 6, 30, 0.2, 0.05
    target = torch.randn(B, N, generator=g, dtype=torch.float64)
    theta = torch.zeros(B, N, dtype=torch.float64)
    start = (theta - target).norm(dim=-1)
    for _ in range(300):
        signs = torch.randint(-1, 2, (B, t, N), generator=g).to(torch.float64)
        scores = -((theta.unsqueeze(1) + eps * signs - target.unsqueeze(1)) ** 2).sum(-1)
        groups = torch.nn.functional.one_hot(signs.long() + 1, 3).to(torch.float64)  # B,t,N,3
        sums = torch.einsum("btng,bt->bgn", groups, scores)
        counts = groups.sum(1).transpose(1, 2).to(torch.int32)
        step, _ = ks_step(sums, counts, eta)
        theta += step
    final = (theta - target).norm(dim=-1)
    assert (start > 1.0).all() and (final < 3 * eta).all()


def test_a_new_policy_also_draws_the_first_action_of_its_episode():
    """The trainer samples a' before learn() says the episode ended; K&S redraws it in place."""
    learner = KohlStone(basis="polynomial:0", t=5, epsilon=50.0)  # p ~ 0, 1/2 or 1 by sign
    learner.setup(CONST, spaces.MultiBinary(64), batch_size=3, seed=1)
    obs = torch.ones(3, 1)
    learner.act(obs)
    before = learner.signs.clone()
    action = learner.act(obs)  # drawn from the policy being evaluated (signs `before`)
    learner.learn(torch.zeros(3), torch.tensor([True, False, True]), None)
    after = learner.signs
    decided = after != 0
    ended = torch.tensor([True, False, True]).unsqueeze(-1)
    assert not torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
    expected_new = (after > 0).long()
    assert torch.equal(action[decided & ended], expected_new[decided & ended])
    kept = (before != 0) & ~ended
    assert torch.equal(action[kept], (before > 0).long()[kept])
    # without the redraw the first action comes from the previous policy
    lagging = KohlStone(basis="polynomial:0", t=5, epsilon=50.0, resample_first_action=False)
    lagging.setup(CONST, spaces.MultiBinary(64), batch_size=3, seed=1)
    lagging.act(obs)
    old = lagging.signs.clone()
    action = lagging.act(obs)
    lagging.learn(torch.zeros(3), torch.ones(3, dtype=torch.bool), None)
    assert torch.equal(action[old != 0], (old > 0).long()[old != 0])


def test_frozen_replicas_do_not_change():
    env = OneStepBandit(4, torch.tensor([1.0, -1.0]))
    learner = KohlStone(basis="polynomial:0", t=3).setup(
        env.observation_space, env.action_space, batch_size=4
    )
    run(learner, env, 7)
    frozen = torch.tensor([False, True, False, True])
    before = {k: v.clone() for k, v in learner.state_dict().items() if isinstance(v, torch.Tensor)}
    action = learner.act(env.reset())
    for _ in range(9):
        obs, reward, done = env.step(action)
        action = learner.act(obs)
        learner.learn(reward, done, None, mask=~frozen)
    for key, value in learner.state_dict().items():
        if isinstance(value, torch.Tensor) and value.dim() > 0:
            assert torch.equal(value[frozen], before[key][frozen]), key
            if key in ("nodes.policy.weight", "iterations"):
                assert not torch.equal(value[~frozen], before[key][~frozen]), key


def test_state_dict_round_trip_continues_identically():
    def make():
        return KohlStone(basis="fourier:2", t=4, eta=0.2, epsilon=0.3).setup(
            ShortCorridor.observation_space, ShortCorridor.action_space, batch_size=5, seed=3
        )

    env = ShortCorridor(5)
    learner = make()
    action = learner.act(env.reset())
    for _ in range(137):
        obs, reward, done = env.step(action)
        action = learner.act(obs)
        learner.learn(reward, done, None)
    assert (learner.iterations > 0).any() and (learner.evaluated > 0).any()
    state = learner.state_dict()
    fresh = make()
    fresh.load_state_dict(state)
    twin = ShortCorridor(5)
    twin.state = env.state.clone()
    a1, a2 = action, action.clone()
    for _ in range(300):
        o1, r1, d1 = env.step(a1)
        o2, r2, d2 = twin.step(a2)
        a1, a2 = learner.act(o1), fresh.act(o2)
        learner.learn(r1, d1, None)
        fresh.learn(r2, d2, None)
        assert torch.equal(a1, a2)
    for (k1, v1), (k2, v2) in zip(
        learner.state_dict().items(), fresh.state_dict().items(), strict=True
    ):
        assert k1 == k2
        if isinstance(v1, torch.Tensor):
            assert torch.equal(v1, v2), k1
    assert "_extra_state" in state and "generator" in state["_extra_state"]


def test_lidar_room_actions_and_parameter_counts():
    learner = KohlStone(basis="identity").setup(LIDAR, spaces.MultiBinary(50), batch_size=3)
    action = learner.act(torch.rand(3, 20) * 14)
    assert action.shape == (3, 50) and action.dtype == torch.long
    assert set(action.unique().tolist()) <= {0, 1}
    assert learner.n_parameters == 50 * 21
    fourier = KohlStone(basis="fourier", order=3).setup(LIDAR, spaces.MultiBinary(50))
    assert fourier.n_parameters == 50 * 61
    discrete = KohlStone(basis="identity").setup(CONST, spaces.Discrete(2), batch_size=2)
    assert discrete.act(torch.ones(2, 1)).shape == (2, 1)


@pytest.mark.parametrize(
    ("kwargs", "obs", "action", "error", "match"),
    [
        ({}, spaces.Discrete(3), spaces.MultiBinary(2), TypeError, "Box observation"),
        ({}, CONST, spaces.Discrete(3), ValueError, "Discrete\\(2\\)"),
        ({}, CONST, spaces.Box(0, 1, (2,)), TypeError, "MultiBinary"),
        ({"t": 0}, CONST, spaces.MultiBinary(2), ValueError, "t must be"),
        ({"eta": 0.0}, CONST, spaces.MultiBinary(2), ValueError, "eta must be"),
        ({"score": "steps"}, CONST, spaces.MultiBinary(2), ValueError, "score must be"),
        ({"basis": "fourier:x"}, CONST, spaces.MultiBinary(2), ValueError, "order"),
    ],
)
def test_clear_errors(kwargs, obs, action, error, match):
    with pytest.raises(error, match=match):
        KohlStone(**kwargs).setup(obs, action)


def test_learn_before_a_transition_and_act_before_setup_fail_clearly():
    with pytest.raises(RuntimeError, match="setup"):
        KohlStone().act(torch.ones(1, 1))
    learner = KohlStone().setup(CONST, spaces.MultiBinary(2))
    learner.act(torch.ones(1, 1))
    with pytest.raises(RuntimeError, match="transition"):
        learner.learn(torch.zeros(1), torch.zeros(1, dtype=torch.bool), None)
