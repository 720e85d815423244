"""Each learning rule against updates computed by hand on tiny inputs.

Inputs are ``x = [x1, 1]`` (one input plus the bias) unless a test says
otherwise. The numbers in the comments are the hand computations the
assertions check. Each rule is tested at settings where a plausible slip
changes the numbers: a temperature other than 1, inputs whose norm is not 1,
traces that are already non-zero when the next one is added.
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
    # a second transition: s2 = [0.5, 1], under the updated weights w0 = [0.589, 0.189],
    # w1 = [-0.2, 0.3]: Q(s2) = [0.589 * 0.5 + 0.189, -0.2 * 0.5 + 0.3] = [0.4835, 0.2],
    # so the greedy a2 = 0; Q(s1, a1 = 0) = 0.589 * 2 + 0.189 = 1.367
    q.act(F([[0.5]]), noise=GREEDY)
    close(q.q_cur, [[[0.4835, 0.2]]])
    assert q.a_cur.item() == 0 and q.greedy_cur.item()
    delta2 = q.learn(F([0.0]), NO)
    close(delta2, [[0.9 * 0.4835 - 1.367]])  # = -0.93185
    # trace of action 0: 0.72 * [1, 1] + x1 = [2.72, 1.72]; w0 += 0.1 * delta2 * trace
    close(q.weight[0, :, 0], [0.589 + 0.1 * -0.93185 * 2.72, 0.189 + 0.1 * -0.93185 * 1.72])
    close(q.weight[0, :, 1], [-0.2, 0.3])  # action 1 has no trace: unchanged
    close(q.trace[0, :, 0], [0.72 * 2.72, 0.72 * 1.72])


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


def test_state_independent_bernoulli_traces_decay_by_gamma_lambda():
    # z = gamma lambda z + (a - p) for a bias-only unit, not lambda z (nor gamma z): with
    # gamma = 0.9, lambda = 0.5 the trace keeps 0.45 of the step's score
    actor = build_node(BernoulliActor(2, alpha=1.0, gamma=0.9, lam=0.5, state_independent=True), 3)
    actor.weight.copy_(F([[[0.0], [math.log(3.0)]]]))  # p = [0.5, 0.75]
    actor.act(F([[9.0, -9.0, 4.0]]), noise=F([[0.6, 0.6]]))  # a = [0, 1]
    actor.act(F([[1.0, 1.0, 1.0]]), noise=F([[0.0, 0.0]]))
    actor.learn(F([0.0]), NO, td_error=F([1.0]))
    # score a - p = [-0.5, 0.25]; theta += 1 * 1 * score; z = 0.45 * score
    close(actor.weight[0, :, 0], [-0.5, math.log(3.0) + 0.25])
    close(actor.trace[0, :, 0], [-0.225, 0.1125])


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


def test_softmax_actor_score_is_divided_by_the_temperature():
    # tau = 0.5: pi(k | x) = softmax(theta_k . x / tau) and
    # grad_theta_k log pi(a | x) = (1[a = k] - pi(k | x)) x / tau (twice the tau = 1 score)
    actor = build_node(SoftmaxActor(1, 2, alpha=0.5, gamma=0.9, lam=0.5, temperature=0.5), 1)
    actor.weight.copy_(F([[[[0.2, 0.1], [0.0, -0.1]]]]))  # theta_0 = [0.2, 0.1], theta_1
    # x0 = [2, 1]: logits [0.5, -0.1], / tau = [1.0, -0.2]; pi_0 = 1 / (1 + e^-1.2) = 0.7685248
    pi0 = 1 / (1 + math.exp(-1.2))
    a = actor.act(F([[2.0]]), noise=F([[[0.9]]]))  # cumsum [0.7685, 1] < 0.9 once: a = 1
    assert a.item() == 1
    close(actor.pi_cur, [[[pi0, 1 - pi0]]])
    actor.act(F([[0.0]]), noise=F([[[0.1]]]))
    actor.learn(F([0.0]), NO, td_error=F([1.0]))
    # score_0 = (0 - 0.7685248) [2, 1] / 0.5 = [-3.0740992, -1.5370496], score_1 = -score_0;
    # theta += 0.5 * 1 * score; trace = gamma lambda score = 0.45 score
    score0 = [-pi0 * 2 / 0.5, -pi0 * 1 / 0.5]
    close(actor.weight[0, 0, 0], [0.2 + 0.5 * score0[0], 0.1 + 0.5 * score0[1]])
    close(actor.weight[0, 0, 1], [0.0 - 0.5 * score0[0], -0.1 - 0.5 * score0[1]])
    close(actor.trace[0, 0], [[0.45 * score0[0], 0.45 * score0[1]], [-0.45 * s for s in score0]])


def test_q_lambda_softmax_exploration_uses_the_temperature():
    soft = build_node(QLambda(1, 3, exploration="softmax", temperature=0.25), 1)
    soft.weight.data[0, -1] = F([0.0, 0.1, 0.2])  # Q(x, .) = [0, 0.1, 0.2] for any x
    # pi = softmax([0, 0.4, 0.8]) = [0.2120, 0.3163, 0.4718] (tau = 1: [0.3006, 0.3322, 0.3672])
    z = [math.exp(v) for v in (0.0, 0.4, 0.8)]
    first = z[0] / sum(z)
    assert soft.act(F([[1.0]]), noise=F([[[first - 1e-3]]])).item() == 0
    assert soft.act(F([[1.0]]), noise=F([[[first + 1e-3]]])).item() == 1  # 0.2130 > 0.2120


def test_td_critic_replacing_traces_replace_where_the_input_is_on():
    critic = build_node(TDCritic(alpha=0.1, gamma=0.9, lam=0.5, traces="replacing"), 2)
    critic.act(F([[1.0, 2.0]]))  # x0 = [1, 2, 1], v = 0
    critic.act(F([[0.0, 1.0]]))  # x1 = [0, 1, 1], v = 0
    delta = critic.learn(F([1.0]), NO)
    close(delta, [1.0])  # 1 + 0.9 * 0 - 0
    # z = x0 (no earlier trace); w = 0.1 * 1 * x0; z *= gamma * lambda = 0.45
    close(critic.weight, [[0.1, 0.2, 0.1]])
    close(critic.trace, [[0.45, 0.9, 0.45]])
    critic.act(F([[3.0, 0.0]]))  # x2 = [3, 0, 1]
    delta = critic.learn(F([0.0]), NO)
    # v(x1) = 0.2 + 0.1 = 0.3, v(x2) = 0.3 + 0.1 = 0.4: delta = 0.9 * 0.4 - 0.3 = 0.06
    close(delta, [0.06])
    # replacing: z = x1 where x1 != 0, else kept: [0.45, 1, 1]
    # (accumulating would give [0.45, 1.9, 1.45]); w += 0.1 * 0.06 * z
    close(critic.weight, [[0.1 + 0.006 * 0.45, 0.2 + 0.006, 0.1 + 0.006]])
    close(critic.trace, [[0.45 * 0.45, 0.45, 0.45]])


def test_td_critic_accumulating_traces_add_the_input():
    critic = build_node(TDCritic(alpha=0.1, gamma=0.9, lam=0.5), 2)
    critic.act(F([[1.0, 2.0]]))
    critic.act(F([[0.0, 1.0]]))
    critic.learn(F([1.0]), NO)
    critic.act(F([[3.0, 0.0]]))
    critic.learn(F([0.0]), NO)
    # as above, with z = 0.45 * x0 + x1 = [0.45, 1.9, 1.45] and delta = 0.06
    close(critic.weight, [[0.1 + 0.006 * 0.45, 0.2 + 0.006 * 1.9, 0.1 + 0.006 * 1.45]])
    close(critic.trace, [[0.45 * 0.45, 0.45 * 1.9, 0.45 * 1.45]])


def test_q_lambda_normalised_step_divides_alpha_by_the_squared_input_norm():
    q = q_unit(normalize_step=True)
    q.act(F([[2.0]]), noise=GREEDY)  # x0 = [2, 1]: Q(s0) = [1.1, -0.1], a0 = 0; |x0|^2 = 5
    q.act(F([[1.0]]), noise=GREEDY)  # Q(s1) = [0.6, 0.1], a1 = 0
    delta = q.learn(F([2.0]), NO)
    close(delta, [[1.44]])  # 2 + 0.9 * 0.6 - 1.1
    # step = alpha / |x0|^2 * delta = 0.1 / 5 * 1.44 = 0.0288 (0.1 / |x0| would be 0.0644);
    # trace of action 0 = x0 = [2, 1]: w0 += 0.0288 * [2, 1]
    close(q.weight[0, :, 0], [0.5 + 0.0576, 0.1 + 0.0288])
    close(q.weight[0, :, 1], [-0.2, 0.3])
    close(q.trace[0, :, 0], [0.72 * 2, 0.72 * 1])


def test_td_critic_normalised_step_divides_alpha_by_the_squared_input_norm():
    critic = build_node(TDCritic(alpha=0.5, gamma=0.9, lam=0.0, normalize_step=True), 1)
    critic.weight.copy_(F([[0.5, 0.0]]))
    critic.act(F([[2.0]]))  # x0 = [2, 1]: v = 1, |x0|^2 = 5
    critic.act(F([[1.0]]))  # v = 0.5
    delta = critic.learn(F([1.0]), NO)
    close(delta, [0.45])  # 1 + 0.9 * 0.5 - 1
    # w += 0.5 / 5 * 0.45 * [2, 1] = 0.045 * [2, 1] (0.5 / |x0| would be 0.1006 * [2, 1])
    close(critic.weight, [[0.5 + 0.09, 0.045]])


def test_q_lambda_replacing_traces_keep_the_entries_whose_input_is_off():
    # Replacing traces act only on the input entries that are on (x != 0): there the taken
    # action's trace becomes x and the other actions' are cleared; an entry that is off
    # keeps (and decays) the trace of every action. Inputs x = [x1, x2, 1]; zero weights,
    # so Q = 0 everywhere and the first action (0) is taken and greedy.
    # (Two units run the population's loop over units, one the single-unit path.)
    for n in (1, 2):
        q = build_node(
            QLambda(n, 2, alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1, traces="replacing",
                    tie_break="first"),
            2,
        )  # fmt: skip
        greedy = F([[[0.99]] * n])
        # pre-existing traces, per unit [action 0, action 1], rows x1, x2, bias
        q.trace.copy_(F([[[3.0, 5.0] * n, [2.0, 4.0] * n, [0.0, 7.0] * n]]))
        q.act(F([[1.0, 0.0]]), noise=greedy)  # x0 = [1, 0, 1]: a0 = 0
        q.act(F([[0.0, 0.0]]), noise=greedy)  # x1 = [0, 0, 1]: a1 = 0 (greedy: no cut)
        delta = q.learn(F([1.0]), NO)
        close(delta, [[1.0] * n])  # 1 + 0.9 * 0 - 0
        # x1, bias on: action 0 -> x = 1, action 1 -> 0; x2 off: [2, 4] kept
        # (replacing there too would give [0, 0]); w = 0.1 * 1 * z; z *= 0.72
        close(q.weight, [[[0.1, 0.0] * n, [0.2, 0.4] * n, [0.1, 0.0] * n]])
        close(q.trace, [[[0.72, 0.0] * n, [1.44, 2.88] * n, [0.72, 0.0] * n]])


def test_q_lambda_replacing_traces_leave_a_gated_off_unit_to_decay():
    # A unit whose output was not used (active False) adds nothing to its traces: with
    # replacing traces they are neither set nor cleared, only used and decayed. The
    # setting of the test above, two units, unit 1 gated off.
    q = build_node(
        QLambda(2, 2, alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1, traces="replacing",
                tie_break="first"),
        2,
    )  # fmt: skip
    greedy = F([[[0.99], [0.99]]])
    q.trace.copy_(F([[[3.0, 5.0] * 2, [2.0, 4.0] * 2, [0.0, 7.0] * 2]]))
    q.act(F([[1.0, 0.0]]), noise=greedy)  # x0 = [1, 0, 1]: both units take action 0
    q.act(F([[0.0, 0.0]]), noise=greedy)
    q.learn(F([1.0]), NO, active=F([[True, False]]))  # delta = 1 for both
    # unit 0 as above; unit 1 keeps z = [[3, 5], [2, 4], [0, 7]] (replacing it at x1 and the
    # bias would give [[0, 0], [2, 4], [0, 0]]): w = 0.1 z, then z *= 0.72
    close(q.weight, [[[0.1, 0.0, 0.3, 0.5], [0.2, 0.4, 0.2, 0.4], [0.1, 0.0, 0.0, 0.7]]])
    trace = [[0.72, 0.0, 2.16, 3.6], [1.44, 2.88, 1.44, 2.88], [0.72, 0.0, 0.0, 5.04]]
    close(q.trace, [trace])


def test_q_lambda_init_value_is_every_action_value_through_the_bias():
    # init_value c sets the bias weights only: Q(x, a) = c for every input x (optimistic
    # initial values), not c * (x1 + 1)
    q = build_node(QLambda(1, 3, init_value=2.0), 1)
    close(q.q_values(F([[3.0, 1.0]])), [[[2.0, 2.0, 2.0]]])
    close(q.q_values(F([[-0.5, 1.0]])), [[[2.0, 2.0, 2.0]]])


def test_reset_clears_the_traces_of_the_masked_replicas_only():
    # reset(mask) starts new episodes: the masked replicas' eligibility traces are cleared
    # (the next update credits only the new episode's inputs); the weights and the other
    # replicas are untouched.
    critic = build_node(TDCritic(alpha=0.1, gamma=0.9, lam=0.5), 1, batch_size=2)
    critic.act(F([[2.0], [2.0]]))  # x0 = [2, 1], v = 0
    critic.act(F([[1.0], [1.0]]))  # x1 = [1, 1], v = 0
    critic.learn(F([1.0, 1.0]), F([False, False]))  # delta = 1: w = 0.1 x0, z = 0.45 x0
    close(critic.trace, [[0.9, 0.45], [0.9, 0.45]])
    critic.reset(F([True, False]))
    close(critic.trace, [[0.0, 0.0], [0.9, 0.45]])
    close(critic.weight, [[0.2, 0.1], [0.2, 0.1]])
    critic.act(F([[0.0], [0.0]]))  # x2 = [0, 1]: v = 0.1; v(x1) = 0.3
    delta = critic.learn(F([0.0, 0.0]), F([False, False]))
    close(delta, [-0.21, -0.21])  # 0.9 * 0.1 - 0.3
    # z = x1 = [1, 1] after the reset, else 0.45 x0 + x1 = [1.9, 1.45]; w += 0.1 delta z
    close(critic.weight, [[0.2 - 0.021, 0.1 - 0.021], [0.2 - 0.021 * 1.9, 0.1 - 0.021 * 1.45]])

    q = build_node(QLambda(1, 2, alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1), 1, batch_size=2)
    q.weight.copy_(F([[[0.5, -0.2], [0.1, 0.3]]]).expand(2, 2, 2))
    greedy = GREEDY.expand(2, 1, 3)
    q.act(F([[1.0], [1.0]]), noise=greedy)  # a0 = 0 (as in two_steps)
    q.act(F([[2.0], [2.0]]), noise=greedy)
    q.learn(F([0.5, 0.5]), F([False, False]))
    weight = q.weight.clone()
    q.reset(F([True, False]))
    trace = [[0.72, 0.0], [0.72, 0.0]]  # gamma lambda [1, 1] on action 0
    close(q.trace, [[[0.0, 0.0], [0.0, 0.0]], trace])
    close(q.weight, weight)


def test_a_masked_replica_takes_no_step():
    # learn(mask=...): the replicas whose mask is False (frozen trials) keep their weights;
    # the others take their usual step (the numbers of the tests above).
    learns = F([False, True])
    critic = build_node(TDCritic(alpha=0.1, gamma=0.9, lam=0.5), 1, batch_size=2)
    critic.act(F([[2.0], [2.0]]))
    critic.act(F([[1.0], [1.0]]))
    delta = critic.learn(F([1.0, 1.0]), F([False, False]), mask=learns)
    close(delta, [1.0, 1.0])  # the TD error is the same; only the step is masked
    close(critic.weight, [[0.0, 0.0], [0.2, 0.1]])  # 0.1 * 1 * x0 where it learns

    actor = build_node(BernoulliActor(1, alpha=0.1, gamma=0.9, lam=0.5), 1, batch_size=2)
    actor.weight.copy_(F([[[0.5, -0.5]], [[0.5, -0.5]]]))
    actor.act(F([[2.0], [2.0]]), noise=F([[0.3], [0.3]]))  # a = 1 (p = 0.6224593)
    actor.act(F([[0.0], [0.0]]), noise=F([[0.99], [0.99]]))
    actor.learn(F([0.0, 0.0]), F([False, False]), td_error=F([2.0, 2.0]), mask=learns)
    close(actor.weight[:, 0], [[0.5, -0.5], [0.6510163, -0.4244919]])  # as bernoulli_actor_step

    q = build_node(QLambda(1, 2, alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1), 1, batch_size=2)
    q.weight.copy_(F([[[0.5, -0.2], [0.1, 0.3]]]).expand(2, 2, 2))
    greedy = GREEDY.expand(2, 1, 3)
    q.act(F([[1.0], [1.0]]), noise=greedy)
    q.act(F([[2.0], [2.0]]), noise=greedy)
    delta = q.learn(F([0.5, 0.5]), F([False, False]), mask=learns)
    close(delta, [[0.89], [0.89]])  # as in the Watkins tests
    close(q.weight[0], [[0.5, -0.2], [0.1, 0.3]])
    close(q.weight[1], [[0.589, -0.2], [0.189, 0.3]])  # w0 + 0.1 * 0.89 * [1, 1]


def test_a_normalised_step_at_an_all_zero_input_is_no_step():
    # bias=False, x = [x1]: at x = [0] there is no ||x||^2 to divide by, so the replica
    # takes no step (alpha / 1e-12 on the trace of earlier inputs would throw w far off)
    critic = build_node(TDCritic(alpha=0.5, gamma=0.9, lam=0.5, normalize_step=True, bias=False), 1)
    critic.act(F([[2.0]]))  # x0 = [2]: |x0|^2 = 4
    critic.act(F([[0.0]]))  # x1 = [0]
    close(critic.learn(F([1.0]), NO), [1.0])  # 1 + 0.9 * 0 - 0
    close(critic.weight, [[0.25]])  # 0.5 / 4 * 1 * 2; z = 0.45 * 2 = 0.9
    critic.act(F([[1.0]]))  # x2 = [1]: v = 0.25
    close(critic.learn(F([1.0]), NO), [1.225])  # 1 + 0.9 * 0.25 - v(x1) = 0
    close(critic.weight, [[0.25]])  # x1 = 0: no step, though z = 0.9 + 0 is not 0
    close(critic.trace, [[0.405]])  # the trace still decays: 0.45 * 0.9


def _gated_accumulating_steps(units):
    """Two gated steps of accumulating Q(lambda) units 0 and 1 (of the test below) in one
    population of ``units``; the weights and traces after each learn, [1, D, n * A]."""
    q = build_node(QLambda(len(units), 2, alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1,
                           tie_break="first"), 1)  # fmt: skip
    assert q.traces == "accumulating"
    cols = [c for u in units for c in (2 * u, 2 * u + 1)]
    # columns [u0 a0, u0 a1, u1 a0, u1 a1], rows x1, bias: unit 1 has a trace on action 0
    q.trace.copy_(F([[[0.0, 0.0, 0.5, 0.0], [0.0, 0.0, 0.5, 0.0]]])[..., cols])
    greedy = F([[[0.99], [0.99]]])[:, units]
    seen = []
    # x0 = [2, 1], zero weights: unit 0 takes action 0, unit 1 explores (0.07 < 0.1): action 1
    q.act(F([[2.0]]), noise=F([[[0.99], [0.07]]])[:, units])
    q.act(F([[1.0]]), noise=greedy)  # x1 = [1, 1]: both take the greedy action 0
    q.learn(F([1.0]), NO, active=F([[True, False]])[:, units])
    seen.append((q.weight.clone(), q.trace.clone()))
    q.act(F([[0.5]]), noise=greedy)  # x2 = [0.5, 1]: both take the greedy action 0
    q.learn(F([0.0]), NO, active=F([[False, True]])[:, units])
    seen.append((q.weight.clone(), q.trace.clone()))
    return seen


def test_q_lambda_accumulating_traces_add_only_for_a_gated_on_unit():
    # Accumulating traces under a credit gate: a gated-on unit adds x to the trace of the
    # action it took; a gated-off unit (its output was not used) adds nothing, its traces
    # are only used and decayed. Unit 0 is on, then off; unit 1 off, then on. Zero weights,
    # alpha = 0.1, gamma * lambda = 0.72; inputs x = [x1, 1]. Run as one population of two
    # units (the kernel's loop over units) and as two populations of one (its one-unit path).
    #
    # learn 1 (transition x0 -> x1, actions a0 = [0, 1]; Q = 0 everywhere):
    #   delta = 1 + 0.9 * 0 - 0 = 1 for both units.
    #   unit 0 (on): z[a0 = 0] = 0 + x0 = [2, 1]; w[0] = 0.1 * 1 * [2, 1] = [0.2, 0.1];
    #     z[0] = 0.72 * [2, 1] = [1.44, 0.72].
    #   unit 1 (off): nothing added (not x0 = [2, 1] on its action a0 = 1); its old trace
    #     [0.5, 0.5] on action 0 is used, w[0] = 0.1 * [0.5, 0.5] = [0.05, 0.05], and decays:
    #     z[0] = 0.72 * 0.5 = 0.36.
    weight1 = [[0.2, 0.0, 0.05, 0.0], [0.1, 0.0, 0.05, 0.0]]
    trace1 = [[1.44, 0.0, 0.36, 0.0], [0.72, 0.0, 0.36, 0.0]]
    # learn 2 (x1 = [1, 1] -> x2 = [0.5, 1], actions a1 = [0, 0], a2 = [0, 0], greedy):
    #   unit 0: Q(x1, 0) = 0.2 + 0.1 = 0.3, max Q(x2) = 0.2 * 0.5 + 0.1 = 0.2:
    #     delta = 0.9 * 0.2 - 0.3 = -0.12; (off) z[0] stays [1.44, 0.72] (accumulating
    #     regardless: [2.44, 1.72]); w[0] += 0.1 * -0.12 * z[0] = [-0.01728, -0.00864];
    #     z[0] = 0.72 * [1.44, 0.72] = [1.0368, 0.5184].
    #   unit 1: Q(x1, 0) = 0.05 + 0.05 = 0.1, max Q(x2) = 0.05 * 0.5 + 0.05 = 0.075:
    #     delta = 0.9 * 0.075 - 0.1 = -0.0325; (on) z[0] = 0.36 + x1 = [1.36, 1.36] (replacing
    #     would give [1, 1]); w[0] += 0.1 * -0.0325 * 1.36 = -0.00442; z[0] = 0.72 * 1.36.
    weight2 = [[0.2 - 0.01728, 0.0, 0.05 - 0.00442, 0.0], [0.1 - 0.00864, 0.0, 0.05 - 0.00442, 0.0]]
    trace2 = [[1.0368, 0.0, 0.9792, 0.0], [0.5184, 0.0, 0.9792, 0.0]]
    expected = [(F([weight1]), F([trace1])), (F([weight2]), F([trace2]))]
    for layout in ([0, 1], [0], [1]):
        cols = [c for u in layout for c in (2 * u, 2 * u + 1)]
        seen = _gated_accumulating_steps(layout)
        for (weight, trace), (w, z) in zip(seen, expected, strict=True):
            close(weight, w[..., cols])
            close(trace, z[..., cols])


def test_bernoulli_actor_gate_applies_to_the_whole_score_vector():
    # The credit gate multiplies the whole score (a - p) x, every input entry and the bias,
    # not the bias alone: a gated-off unit adds nothing to any entry of its trace, which is
    # only used and decayed. Two units over x = [x1, x2, 1] (D = 3), zero weights (p = 1/2
    # at x0 and x1), alpha = 0.5, gamma * lambda = 0.45; unit 0 is on, then off; unit 1
    # off, then on, with an earlier trace [0.2, 0.4, -0.2].
    actor = build_node(BernoulliActor(2, alpha=0.5, gamma=0.9, lam=0.5), 2)
    actor.trace.copy_(F([[[0.0, 0.0, 0.0], [0.2, 0.4, -0.2]]]))
    actor.act(F([[2.0, -1.0]]), noise=F([[0.1, 0.9]]))  # x0 = [2, -1, 1]: a0 = [1, 0]
    actor.act(F([[0.5, 2.0]]), noise=F([[0.9, 0.1]]))  # x1 = [0.5, 2, 1]: a1 = [0, 1]
    close(actor.p_prev, [[0.5, 0.5]])
    actor.learn(F([0.0]), NO, td_error=F([2.0]), active=F([[True, False]]))
    # unit 0 (on): z = (1 - 0.5) x0 = [1, -0.5, 0.5]; w = 0.5 * 2 * z; z *= 0.45
    # unit 1 (off): not z += (0 - 0.5) x0 = [-1, 0.5, -0.5], on no entry (gating the bias
    #   alone would leave [-1, 0.5] in); w = 0.5 * 2 * [0.2, 0.4, -0.2]; z *= 0.45
    close(actor.weight, [[[1.0, -0.5, 0.5], [0.2, 0.4, -0.2]]])
    close(actor.trace, [[[0.45, -0.225, 0.225], [0.09, 0.18, -0.09]]])
    actor.act(F([[0.0, 3.0]]), noise=F([[0.5, 0.5]]))  # x2 = [0, 3, 1] (its draws unused)
    actor.learn(F([0.0]), NO, td_error=F([-1.0]), active=F([[False, True]]))
    # unit 0 (off): not z += (0 - 0.5) x1; w += 0.5 * -1 * [0.45, -0.225, 0.225]; z *= 0.45
    # unit 1 (on): z = [0.09, 0.18, -0.09] + (1 - 0.5) x1 = [0.34, 1.18, 0.41];
    #   w += 0.5 * -1 * z = [-0.17, -0.59, -0.205]; z *= 0.45 = [0.153, 0.531, 0.1845]
    close(actor.weight, [[[0.775, -0.3875, 0.3875], [0.03, -0.19, -0.405]]])
    close(actor.trace, [[[0.2025, -0.10125, 0.10125], [0.153, 0.531, 0.1845]]])
