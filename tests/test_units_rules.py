"""Each learning rule against updates computed by hand on tiny inputs.

Inputs are ``x = [x1, 1]`` (one input plus the bias). The numbers in the
comments are the hand computations the assertions check.
"""

from __future__ import annotations

import math

import pytest
import torch

from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from tests.helpers import build_node

pytestmark = pytest.mark.usefixtures("both_kernels")  # native and eager paths

F = torch.tensor
NO = F([False])
YES = F([True])


def close(actual, expected):
    torch.testing.assert_close(
        actual, torch.as_tensor(expected, dtype=actual.dtype), atol=1e-6, rtol=0
    )


def q_unit(**kw):
    kw = dict(alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1) | kw
    q = build_node(QLambda(1, 2, **kw), 1)
    # Q(s, 0) = 0.5 x1 + 0.1, Q(s, 1) = -0.2 x1 + 0.3   (weight is [B, D, n*A])
    q.weight.copy_(F([[[0.5, -0.2], [0.1, 0.3]]]))
    return q


# noise per unit: [u, tie-break draw per action]; u < epsilon explores, with the
# random action floor(u / epsilon * A)
GREEDY = F([[[0.99, 0.5, 0.5]]])  # no exploration
EXPLORE_1 = F([[[0.07, 0.5, 0.5]]])  # explore (0.07 < 0.1): action floor(0.7 * 2) = 1


def two_steps(q, second_noise, done=NO, reward=0.5):
    a0 = q.act(F([[1.0]]), noise=GREEDY)  # Q(s0) = [0.6, 0.1] -> a0 = 0
    a1 = q.act(F([[2.0]]), noise=second_noise)  # Q(s1) = [1.1, -0.1]
    delta = q.learn(F([reward]), done)
    return a0, a1, delta


def test_watkins_q_lambda_cuts_traces_after_an_exploratory_action():
    q = q_unit()
    a0, a1, delta = two_steps(q, EXPLORE_1)
    assert a0.item() == 0 and a1.item() == 1 and not q.greedy_cur.item()
    close(delta, [[0.89]])  # 0.5 + 0.9 * max(1.1, -0.1) - 0.6
    close(q.weight[0, :, 0], [0.589, 0.189])  # w0 + 0.1 * 0.89 * [1, 1]
    close(q.weight[0, :, 1], [-0.2, 0.3])
    close(q.trace, torch.zeros(1, 2, 2))  # a1 was exploratory: traces cut


def test_watkins_q_lambda_keeps_traces_after_a_greedy_action():
    q = q_unit()
    a0, a1, delta = two_steps(q, GREEDY)
    assert a1.item() == 0 and q.greedy_cur.item()
    close(delta, [[0.89]])
    close(q.trace[0, :, 0], [0.72, 0.72])  # gamma * lambda * [1, 1]
    close(q.trace[0, :, 1], [0.0, 0.0])
    # a second transition: s2 = [0.5, 1], greedy a2 = 0 (Q = [0.3445, 0.08]... )
    q.act(F([[0.5]]), noise=GREEDY)
    # Q(s1, 0) = 0.589*2 + 0.189 = 1.367, Q(s2) = [0.589*0.5 + 0.189, -0.1 + 0.3] = [0.4835, 0.2]
    delta2 = q.learn(F([0.0]), NO)
    close(delta2, [[0.9 * 0.4835 - 1.367]])  # -0.93185
    # trace: 0.72 * [1, 1] + [2, 1] = [2.72, 1.72]; w0 += 0.1 * delta2 * trace
    close(q.weight[0, :, 0], [0.589 + 0.1 * -0.93185 * 2.72, 0.189 + 0.1 * -0.93185 * 1.72])


def test_sarsa_lambda_bootstraps_from_the_next_action_and_never_cuts():
    q = q_unit(algorithm="sarsa")
    _, a1, delta = two_steps(q, EXPLORE_1)
    assert a1.item() == 1
    close(delta, [[-0.19]])  # 0.5 + 0.9 * Q(s1, 1) - 0.6 = 0.5 - 0.09 - 0.6
    close(q.weight[0, :, 0], [0.481, 0.081])  # w0 - 0.019 * [1, 1]
    close(q.trace[0, :, 0], [0.72, 0.72])  # not cut


def test_q_lambda_does_not_bootstrap_at_episode_end_and_clears_traces():
    q = q_unit()
    _, _, delta = two_steps(q, GREEDY, done=YES)
    close(delta, [[-0.1]])  # 0.5 - 0.6
    close(q.trace, torch.zeros(1, 2, 2))


def test_replacing_traces_set_the_taken_action_and_clear_the_others():
    q = q_unit(traces="replacing", lam=1.0, gamma=1.0)
    q.trace.copy_(F([[[3.0, 5.0], [0.0, 7.0]]]))  # pre-existing traces
    q.act(F([[1.0]]), noise=GREEDY)
    q.act(F([[0.0]]), noise=GREEDY)
    q.learn(F([0.0]), NO)
    # x0 = [1, 1]: both entries on -> action 0 trace = x, action 1 trace cleared
    close(q.trace[0], [[1.0, 0.0], [1.0, 0.0]])


def test_epsilon_greedy_and_softmax_sampling_from_noise():
    q = q_unit()
    q.act(F([[1.0]]), noise=GREEDY)
    assert q.a_cur.item() == 0
    # ties (here Q = 0 for both actions) go to the larger tie-break draw, or to
    # the first action with tie_break="first"
    tied = build_node(QLambda(1, 2, epsilon=0.0), 1)
    assert tied.act(F([[1.0]]), noise=F([[[0.5, 0.2, 0.9]]])).item() == 1
    assert tied.act(F([[1.0]]), noise=F([[[0.5, 0.9, 0.2]]])).item() == 0
    first = build_node(QLambda(1, 2, epsilon=0.0, tie_break="first"), 1)
    assert first.noise_shape() == (1, 1, 1)
    assert first.act(F([[1.0]]), noise=F([[[0.5]]])).item() == 0
    # the random action is uniform given exploration: u in [0, eps/A) -> 0, ...
    three = build_node(QLambda(1, 3, epsilon=0.3, tie_break="first"), 1)
    three.weight.data[0, -1, 2] = 1.0  # greedy action 2
    picks = [three.act(F([[1.0]]), noise=F([[[u]]])).item() for u in (0.05, 0.15, 0.25, 0.35)]
    assert picks == [0, 1, 2, 2]
    soft = build_node(QLambda(1, 2, exploration="softmax", temperature=0.5), 1)
    soft.weight.copy_(F([[[0.5, -0.2], [0.1, 0.3]]]))
    # Q(s0) = [0.6, 0.1]; pi = softmax([1.2, 0.2]) = [0.7310586, 0.2689414]
    assert soft.noise_shape() == (1, 1, 1)
    assert soft.act(F([[1.0]]), noise=F([[[0.73]]])).item() == 0
    assert soft.act(F([[1.0]]), noise=F([[[0.7311]]])).item() == 1


def test_bernoulli_actor_step():
    actor = build_node(BernoulliActor(1, alpha=0.1, gamma=0.9, lam=0.5), 1)
    actor.weight.copy_(F([[[0.5, -0.5]]]))
    a = actor.act(F([[2.0]]), noise=F([[0.3]]))  # p = sigmoid(0.5) = 0.6224593 > 0.3
    assert a.item() == 1
    close(actor.p_cur, [[1 / (1 + math.exp(-0.5))]])
    actor.act(F([[0.0]]), noise=F([[0.99]]))
    actor.learn(F([0.0]), NO, td_error=F([2.0]))
    # score = (1 - 0.6224593) * [2, 1]; theta += 0.1 * 2 * score
    close(actor.weight[0, 0], [0.6510163, -0.4244919])
    close(actor.trace[0, 0], [0.45 * 0.7550814, 0.45 * 0.3775407])


def test_state_independent_bernoulli_actor_ignores_its_input():
    actor = build_node(BernoulliActor(2, alpha=1.0, state_independent=True), 3)
    assert actor.weight.shape == (1, 2, 1)
    actor.weight.copy_(F([[[0.0], [math.log(3.0)]]]))  # p = [0.5, 0.75]
    out = actor.act(F([[9.0, -9.0, 4.0]]), noise=F([[0.6, 0.6]]))
    assert out.tolist() == [[0, 1]]
    actor.act(F([[1.0, 1.0, 1.0]]), noise=F([[0.0, 0.0]]))
    actor.learn(F([0.0]), YES, td_error=F([1.0]))
    close(actor.weight[0, :, 0], [0.0 - 0.5, math.log(3.0) + 0.25])  # + (a - p)


def test_softmax_actor_step():
    actor = build_node(SoftmaxActor(1, 3, alpha=0.5, lam=0.0, state_independent=True), 0)
    actor.weight.copy_(F([[[[0.0], [1.0], [2.0]]]]))
    # pi = softmax([0, 1, 2]) = [0.0900306, 0.2447285, 0.6652410]; cumsum < 0.2 once -> a = 1
    a = actor.act(noise=F([[[0.2]]]))
    assert a.item() == 1
    actor.act(noise=F([[[0.99]]]))
    actor.learn(F([0.0]), NO, td_error=F([-1.0]))
    # theta += 0.5 * -1 * (onehot(1) - pi)
    close(actor.weight[0, 0, :, 0], [0.0450153, 0.6223643, 2.3326205])
    close(actor.trace, torch.zeros(1, 1, 3, 1))  # lambda = 0


def test_td_lambda_critic_two_steps():
    critic = build_node(TDCritic(alpha=0.1, gamma=0.9, lam=0.5), 1)
    critic.weight.copy_(F([[1.0, 0.5]]))
    critic.act(F([[2.0]]))  # v = 2.5
    critic.act(F([[1.0]]))  # v = 1.5
    delta = critic.learn(F([1.0]), NO)
    close(delta, [-0.15])  # 1 + 0.9 * 1.5 - 2.5
    close(critic.weight, [[0.97, 0.485]])
    close(critic.trace, [[0.9, 0.45]])
    critic.act(F([[0.0]]))
    delta = critic.learn(F([0.0]), YES)
    close(delta, [-1.455])  # terminal: 0 - v(s1) = -(0.97 + 0.485)
    close(critic.weight, [[0.97 - 0.1455 * 1.9, 0.485 - 0.1455 * 1.45]])
    close(critic.trace, [[0.0, 0.0]])


def test_actor_without_td_error_is_an_error():
    actor = build_node(BernoulliActor(1), 1)
    actor.act(F([[0.0]]))
    actor.act(F([[0.0]]))
    with pytest.raises(ValueError, match="needs a TD error"):
        actor.learn(F([0.0]), NO)
