"""Learning happens: each unit kind solves a small problem with a known answer.

Every test runs several replicas with a fixed seed. The margins below come from
runs over several seeds (noted per test), so a failure by chance would need a
many-standard-error deviation.
"""

from __future__ import annotations

import math

import pytest
import torch

from coagents.network import CoagentNetwork, Wire
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from tests.toy_envs import Chain, ShortCorridor, TwoArmedBandit, run

pytestmark = pytest.mark.usefixtures("both_kernels")  # native and eager paths


def test_bernoulli_actor_critic_picks_the_better_arm():
    env = TwoArmedBandit(16, means=(0.0, 1.0), seed=0)
    net = CoagentNetwork(
        {
            "critic": Wire(TDCritic(alpha=0.1, gamma=0.0, lam=0.0), ["obs"]),
            "arm": Wire(BernoulliActor(1, alpha=0.1, lam=0.0), ["obs"], critic="critic"),
        },
        output="arm",
        observation_space=env.observation_space,
        action_space=env.action_space,
        batch_size=16,
    )
    run(net, env, 500)
    p_better = net.nodes["arm"].probabilities()
    # seeds 0-4 give min p in [0.977, 0.983] after 500 pulls (start: 0.5)
    assert p_better.min() > 0.9


def test_watkins_q_lambda_solves_a_chain_and_learns_optimal_values():
    env = Chain(8, n=6)
    net = CoagentNetwork(
        {"q": Wire(QLambda(1, 2, alpha=0.3, gamma=0.9, lam=0.8, epsilon=0.1, bias=False), ["obs"])},
        output="q",
        observation_space=env.observation_space,
        action_space=env.action_space,
        batch_size=8,
    )
    run(net, env, 2000)
    w = net.nodes["q"].unit_weights()[:, 0]  # [B, A, D]: one-hot inputs, so w = Q
    assert (w[:, 1, :5] > w[:, 0, :5]).all(), "greedy policy is not 'right' everywhere"
    optimal = 0.9 ** torch.arange(4, -1, -1.0)  # Q*(s, right) = gamma^(steps to the goal - 1)
    # Watkins's Q(lambda) learns the greedy values (seeds 0-3: error < 1e-6)
    torch.testing.assert_close(w[:, 1, :5], optimal.expand(8, 5), atol=0.02, rtol=0)


def test_sarsa_lambda_solves_the_chain():
    env = Chain(8, n=6)
    net = CoagentNetwork(
        {
            "q": Wire(
                QLambda(
                    1, 2, alpha=0.3, gamma=0.9, lam=0.8, epsilon=0.1, bias=False, algorithm="sarsa"
                ),
                ["obs"],
            )
        },
        output="q",
        observation_space=env.observation_space,
        action_space=env.action_space,
        batch_size=8,
    )
    run(net, env, 2000)
    w = net.nodes["q"].unit_weights()[:, 0]
    assert (w[:, 1, :5] > w[:, 0, :5]).all()
    # Sarsa learns the values of its epsilon-greedy policy: below the greedy ones
    # (seeds 0-3: max error 0.048-0.074)
    optimal = 0.9 ** torch.arange(4, -1, -1.0)
    assert ((w[:, 1, :5] - optimal).abs() < 0.15).all()
    assert (w[:, 1, :4] < optimal[:4]).float().mean() > 0.5


def corridor_return(p: torch.Tensor) -> torch.Tensor:
    return (2 * p - 4) / (p * (1 - p))


def test_softmax_actor_critic_approaches_the_short_corridor_optimum():
    env = ShortCorridor(16)
    net = CoagentNetwork(
        {
            "critic": Wire(TDCritic(alpha=0.05, gamma=1.0, lam=0.9), ["obs"]),
            "pi": Wire(
                SoftmaxActor(1, 2, alpha=0.001, gamma=1.0, lam=0.9, state_independent=True),
                [],
                critic="critic",
            ),
        },
        output="pi",
        observation_space=env.observation_space,
        action_space=env.action_space,
        batch_size=16,
    )
    run(net, env, 20000)
    p_right = net.nodes["pi"].probabilities()[:, 0, 1]
    p_star = 2 - math.sqrt(2)
    # seeds 0-1: mean 0.603-0.609 (replica std 0.034, so the mean's SE is ~0.009)
    assert abs(p_right.mean().item() - p_star) < 0.05
    assert ((p_right > 0.45) & (p_right < 0.72)).all()
    j_star = -(6 + 4 * math.sqrt(2))
    assert corridor_return(p_right).mean() > j_star - 0.3  # J(0.5) = -12, J* = -11.657
