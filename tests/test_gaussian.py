"""The Gaussian actor's rule against updates computed by hand.

One unit over ``x = [x1, 1]``: ``mu(x) = 0.5 x1 - 0.2``, ``sigma = 0.5``,
alpha 0.1, alpha_sigma 0.05, gamma 0.9, lambda 0.8, bounds [-1, 1.5]. The
first action is drawn at ``x1 = 2`` with ``u = Phi(2)``: ``mu = 0.8``,
``a = 0.8 + 0.5 * 2 = 1.8``, executed as ``clip(1.8) = 1.5``; then the TD
error 2 arrives.
"""

from __future__ import annotations

import math

import pytest
import torch
from gymnasium import spaces

from coagents.network import CoagentNetwork, Wire
from coagents.units import GaussianActor, TDCritic
from tests.helpers import build_node

F = torch.tensor
NO, YES = F([False]), F([True])
PHI_2 = 0.5 * (1.0 + math.erf(2.0 / math.sqrt(2.0)))  # u with Phi^-1(u) = 2
PHI_1 = 0.5 * (1.0 + math.erf(1.0 / math.sqrt(2.0)))  # u with Phi^-1(u) = 1


def close(actual, expected, atol=1e-5):
    torch.testing.assert_close(
        actual, torch.as_tensor(expected, dtype=actual.dtype), atol=atol, rtol=0
    )


def actor(**kw):
    kw = dict(alpha=0.1, alpha_sigma=0.05, gamma=0.9, lam=0.8, sigma=0.5, low=-1.0, high=1.5) | kw
    unit = build_node(GaussianActor(1, **kw), 1)
    unit.weight.copy_(F([[[0.5, -0.2]]]))
    return unit


def step(unit, terminated=NO, truncated=None, td_error=2.0):
    out = unit.act(F([[2.0]]), noise=F([[PHI_2]]))
    unit.act(F([[0.0]]), noise=F([[0.5]]))
    unit.learn(F([0.0]), terminated, truncated, td_error=F([td_error]))
    return out


def test_the_executed_action_is_clipped_but_the_score_is_at_the_sample():
    unit = actor()
    out = step(unit)
    close(out, [[1.5]])  # clip(1.8, -1, 1.5)
    close(unit.a_prev, [[1.8]])  # the sample itself
    # scaled score: (a - mu) x = 1.0 * [2, 1]; theta += 0.1 * 2 * [2, 1]
    close(unit.weight[0, 0], [0.9, 0.0])
    # score_s = (a - mu)^2 / sigma^2 - 1 = 1 / 0.25 - 1 = 3; s += 0.05 * 2 * 3 = 0.3
    close(unit.log_sigma, [[math.log(0.5) + 0.3]])
    close(unit.trace[0, 0], [0.72 * 2, 0.72 * 1])  # gamma lambda z
    close(unit.trace_sigma, [[0.72 * 3]])


def test_the_unscaled_mean_score_divides_by_sigma_squared():
    unit = actor(scale_mean_score=False)
    step(unit)
    # score: (a - mu) / sigma^2 x = 4 * [2, 1]; theta += 0.2 * [8, 4]
    close(unit.weight[0, 0], [0.5 + 1.6, -0.2 + 0.8])
    close(unit.trace[0, 0], [0.72 * 8, 0.72 * 4])
    # the choice in numbers: the scaled step is the plain one times sigma^2
    scaled = actor()
    step(scaled)
    plain_step = unit.weight[0, 0] - F([0.5, -0.2])
    close(scaled.weight[0, 0] - F([0.5, -0.2]), plain_step * 0.25)


def test_a_normalised_step_divides_the_mean_step_by_the_input_norm():
    unit = actor(normalize_step=True)
    step(unit)
    # alpha / |x|^2 = 0.1 / (2^2 + 1) = 0.02; theta += 0.02 * 2 * [2, 1]
    close(unit.weight[0, 0], [0.58, -0.16])
    close(unit.log_sigma, [[math.log(0.5) + 0.3]])  # the log std's step is not divided


def test_a_fixed_sigma_stays_and_the_learned_one_keeps_its_range():
    fixed = actor(learn_sigma=False)
    step(fixed)
    close(fixed.log_sigma, [[math.log(0.5)]])
    close(fixed.weight[0, 0], [0.9, 0.0])  # the mean learns as before
    floor = actor(sigma_min=0.4)
    step(floor, td_error=-10.0)  # s += 0.05 * -10 * 3 = -1.5: below log 0.4
    close(floor.log_sigma, [[math.log(0.4)]])
    ceiling = actor(sigma_max=0.6)
    step(ceiling)  # s += 0.3: log 0.5 + 0.3 = log 0.675, above log 0.6
    close(ceiling.log_sigma, [[math.log(0.6)]])


@pytest.mark.parametrize(("terminated", "truncated"), [(YES, None), (NO, YES), (YES, YES)])
def test_traces_are_cleared_at_either_end(terminated, truncated):
    unit = actor()
    step(unit, terminated, truncated)
    close(unit.weight[0, 0], [0.9, 0.0])  # the same step: the critic owns the bootstrap
    close(unit.trace, torch.zeros(1, 1, 2))
    close(unit.trace_sigma, torch.zeros(1, 1))


def test_the_next_step_scores_its_action_at_the_mean_and_sigma_it_was_drawn_with():
    """The score of a transition is taken at the mu and sigma its action was sampled with
    (cached at act), not at the parameters the update before it has since changed."""
    unit = actor()
    unit.act(F([[2.0]]), noise=F([[PHI_2]]))  # a0 = 1.8 at mu = 0.8, sigma = 0.5
    unit.act(F([[0.0]]), noise=F([[PHI_1]]))  # a1 = -0.2 + 0.5 * 1 = 0.3 at mu = -0.2
    unit.learn(F([0.0]), NO, td_error=F([2.0]))  # as above: theta = [0.9, 0], s = log 0.5 + 0.3
    close(unit.weight[0, 0], [0.9, 0.0])
    unit.act(F([[1.0]]), noise=F([[0.5]]))
    unit.learn(F([0.0]), NO, td_error=F([1.0]))
    # a1's score: a - mu = 0.3 - (-0.2) = 0.5: score_mu = 0.5 * [0, 1], score_s =
    # 0.25 / 0.25 - 1 = 0 (at the new parameters mu = 0, sigma = 0.5 e^0.3 it would be
    # 0.3 * [0, 1] and -0.4512). z = 0.72 * [2, 1] + [0, 0.5] = [1.44, 1.22]; z_s = 2.16
    close(unit.weight[0, 0], [0.9 + 0.1 * 1.44, 0.0 + 0.1 * 1.22])
    close(unit.log_sigma, [[math.log(0.5) + 0.3 + 0.05 * 2.16]])
    close(unit.trace[0, 0], [0.72 * 1.44, 0.72 * 1.22])
    close(unit.trace_sigma, [[0.72 * 2.16]])


def test_a_unit_gated_off_takes_no_step_on_either_parameter():
    """A unit whose output was not used (active False) adds no score to either trace."""
    kw = dict(alpha=0.1, alpha_sigma=0.05, gamma=0.9, lam=0.8, sigma=0.5, low=-1.0, high=1.5)
    unit = build_node(GaussianActor(2, **kw), 1)
    unit.weight.copy_(F([[[0.5, -0.2], [0.5, -0.2]]]))
    unit.act(F([[2.0]]), noise=F([[PHI_2, PHI_2]]))
    unit.act(F([[0.0]]), noise=F([[0.5, 0.5]]))
    unit.learn(F([0.0]), NO, td_error=F([2.0]), active=F([[True, False]]))
    close(unit.weight[0], [[0.9, 0.0], [0.5, -0.2]])  # unit 0: the step of the tests above
    close(unit.log_sigma, [[math.log(0.5) + 0.3, math.log(0.5)]])
    close(unit.trace[0], [[0.72 * 2, 0.72 * 1], [0.0, 0.0]])
    close(unit.trace_sigma, [[0.72 * 3, 0.0]])


def two_replicas():
    """The unit of actor() for two replicas, one step as in step() taken by both."""
    kw = dict(alpha=0.1, alpha_sigma=0.05, gamma=0.9, lam=0.8, sigma=0.5, low=-1.0, high=1.5)
    unit = build_node(GaussianActor(1, **kw), 1, batch_size=2)
    unit.weight.copy_(F([[[0.5, -0.2]], [[0.5, -0.2]]]))
    unit.act(F([[2.0], [2.0]]), noise=F([[PHI_2], [PHI_2]]))
    unit.act(F([[0.0], [0.0]]), noise=F([[0.5], [0.5]]))
    return unit


def test_a_masked_replica_takes_no_step():
    """learn(mask=...): a replica whose mask is False keeps its mean weights and its sigma."""
    unit = two_replicas()
    unit.learn(F([0.0, 0.0]), F([False, False]), td_error=F([2.0, 2.0]), mask=F([False, True]))
    close(unit.weight[:, 0], [[0.5, -0.2], [0.9, 0.0]])
    close(unit.log_sigma, [[math.log(0.5)], [math.log(0.5) + 0.3]])


def test_reset_clears_both_traces_of_the_masked_replicas_only():
    """reset(mask): the masked replicas start an episode: z_theta and z_s cleared."""
    unit = two_replicas()
    unit.learn(F([0.0, 0.0]), F([False, False]), td_error=F([2.0, 2.0]))
    weight = unit.weight.clone()
    unit.reset(F([True, False]))
    close(unit.trace[:, 0], [[0.0, 0.0], [0.72 * 2, 0.72 * 1]])
    close(unit.trace_sigma, [[0.0], [0.72 * 3]])
    close(unit.weight, weight)


def test_greedy_mode_is_the_clipped_mean_and_draws_nothing():
    unit = actor()
    unit.act(F([[2.0]]), noise=F([[PHI_2]]))
    before = {k: v.clone() for k, v in unit.state_dict().items()}
    unit.eval()
    close(unit.act(F([[2.0]])), [[0.8]])
    close(unit.act(F([[5.0]])), [[1.5]])  # mu = 2.3, clipped
    close(unit.act(F([[-5.0]])), [[-1.0]])
    assert all(torch.equal(v, unit.state_dict()[k]) for k, v in before.items())
    with pytest.raises(RuntimeError, match="greedy"):
        unit.learn(F([0.0]), NO, td_error=F([1.0]))


def test_samples_follow_the_gaussian():
    unit = build_node(GaussianActor(1, sigma=2.0), 1, batch_size=20000)
    unit.weight.data[..., -1] = 3.0  # mu = 3
    g = torch.Generator().manual_seed(0)
    a = unit.act(torch.zeros(20000, 1), noise=torch.rand(20000, 1, generator=g))
    # mean and std of 20000 draws: standard errors 0.014 and 0.010
    assert abs(a.mean().item() - 3.0) < 0.06 and abs(a.std().item() - 2.0) < 0.05


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="sigma_min must be > 0"):
        GaussianActor(1, sigma_min=0.0)
    with pytest.raises(ValueError, match="low must be below high"):
        build_node(GaussianActor(1, low=1.0, high=1.0), 1)
    with pytest.raises(ValueError, match="high must be a number or 2 values"):
        build_node(GaussianActor(2, high=[1.0, 2.0, 3.0]), 1)
    with pytest.raises(ValueError, match="sigma0: values must lie in"):
        build_node(GaussianActor(1, sigma=1e-4), 1)
    with pytest.raises(ValueError, match="needs a TD error"):
        unit = build_node(GaussianActor(1), 1)
        unit.act(F([[0.0]]))
        unit.learn(F([0.0]), NO)


def test_actor_critic_learns_a_continuous_bandit():
    """Reward -(a - 2)^2 in one-step episodes: the mean moves to 2 and sigma shrinks."""
    B = 16
    net = CoagentNetwork(
        {
            "critic": Wire(TDCritic(alpha=0.1, gamma=0.0, lam=0.0), ["obs"]),
            "actor": Wire(
                GaussianActor(1, alpha=0.02, alpha_sigma=0.005, lam=0.0, low=-5.0, high=5.0),
                ["obs"],
                critic="critic",
            ),
        },
        output="actor",
    ).setup(spaces.Box(0.0, 1.0, (1,)), spaces.Box(-5.0, 5.0, (1,)), batch_size=B, seed=0)
    obs, ended = torch.ones(B, 1), torch.ones(B, dtype=torch.bool)
    action = net.act(obs)
    for _ in range(1500):
        reward = -((action[:, 0] - 2.0) ** 2)
        action = net.act(obs)
        net.learn(reward, ended, None)
    mu = net.nodes["actor"].mean(torch.ones(B, 2))
    sigma = net.nodes["actor"].log_sigma.exp()
    # from mu = 0, sigma = 1; measured over all 16 trials with seeds 0, 1, 2: |mu - 2| at
    # most 0.016, 0.019, 0.037 and sigma at most 0.19, 0.19, 0.20 (thresholds: 5x, 2.5x)
    assert (mu - 2.0).abs().max() < 0.2
    assert sigma.max() < 0.5


def test_bounds_may_be_infinite_on_one_side_per_unit_but_not_nan_or_inverted():
    def build(low, high):
        return build_node(GaussianActor(2, low=low, high=high), 1, batch_size=3)

    unit = build([-math.inf, -1.0], [0.5, math.inf])
    with torch.no_grad():
        unit.weight[..., -1] = torch.tensor([0.5, -1.0])  # means at the finite bounds
    action = torch.cat([unit.act(torch.zeros(3, 1)) for _ in range(50)])
    assert float(action[:, 0].max()) == 0.5 and float(action[:, 1].min()) == -1.0
    assert float(action[:, 0].min()) < 0.0 and float(action[:, 1].max()) > -0.5
    with pytest.raises(ValueError, match="low must not be NaN"):
        build([math.nan, 0.0], None)
    with pytest.raises(ValueError, match="low must be below high"):
        build([math.inf, 0.0], None)
    with pytest.raises(ValueError, match="low must be below high"):
        build(None, [-math.inf, 1.0])
