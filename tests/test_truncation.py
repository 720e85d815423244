"""Termination vs truncation in every learning rule, against updates computed by hand.

Gymnasium's meaning: ``terminated`` is a terminal state (no bootstrap);
``truncated`` is a cut from outside the MDP (a time limit), where the TD
learners bootstrap from the episode's *final* observation (cached by
``act_final``), and then clear their traces. A replica with both flags counts
as terminated. The unit tests use the numbers of ``tests/test_units_rules.py``
(inputs ``x = [x1, 1]``) and run on the native kernels and on the eager code.

Every truncated case is checked against the two wrong readings as well: the
update as if the episode had terminated, and as if it had gone on into the
next episode's first observation (the comments give all three).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from coagents.baselines import KohlStone, NaturalActorCritic
from coagents.network import CoagentNetwork, Wire
from coagents.nodes import Multiplexer
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from coagents.vector_env import make_vector_env
from tests.helpers import build_node

pytestmark = pytest.mark.usefixtures("both_kernels")  # native and eager paths

F = torch.tensor
NO, YES = F([False]), F([True])
GREEDY = F([[[0.99, 0.5, 0.5]]])  # no exploration (epsilon = 0.1)
EXPLORE_1 = F([[[0.07, 0.5, 0.5]]])  # explores: action floor(0.07 / 0.1 * 2) = 1


def close(actual, expected):
    torch.testing.assert_close(
        actual, torch.as_tensor(expected, dtype=actual.dtype), atol=1e-6, rtol=0
    )


def q_unit(**kw):
    kw = dict(alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.1) | kw
    q = build_node(QLambda(1, 2, **kw), 1)
    # Q(x, 0) = 0.5 x + 0.1, Q(x, 1) = -0.2 x + 0.3
    q.weight.copy_(F([[[0.5, -0.2], [0.1, 0.3]]]))
    return q


def end_of_episode(q, terminated, truncated, final_noise=GREEDY, reward=0.5, noise=GREEDY):
    """s0: x = 1 (a0 = 0, Q = 0.6); the episode ends there; s_final: x = 3; s1: x = 2."""
    q.act(F([[1.0]]), noise=noise)
    q.act_final(F([[3.0]]), noise=final_noise)  # Q(s_final) = [1.6, -0.3]
    q.act(F([[2.0]]), noise=GREEDY)  # Q(s1) = [1.1, -0.1]: the next episode
    return q.learn(F([reward]), terminated, truncated)


@pytest.mark.parametrize("algorithm", ["watkins", "sarsa"])
def test_q_lambda_truncated_step_bootstraps_from_the_final_observation(algorithm):
    q = q_unit(algorithm=algorithm)
    delta = end_of_episode(q, NO, YES)
    # 0.5 + 0.9 * Q(s_final, 0) - 0.6 = 1.34  (terminated: -0.1; on into s1: 0.89)
    close(delta, [[1.34]])
    close(q.weight[0, :, 0], [0.634, 0.234])  # w0 + 0.1 * 1.34 * [1, 1]
    close(q.weight[0, :, 1], [-0.2, 0.3])
    close(q.trace, torch.zeros(1, 2, 2))  # cleared: the next episode starts afresh
    # the next transition (s1 -> s2: x = 0.5) starts from clear traces
    q.act(F([[0.5]]), noise=GREEDY)
    delta = q.learn(F([0.0]), NO, NO)
    # Q(s1, 0) = 0.634 * 2 + 0.234 = 1.502; Q(s2, 0) = 0.551 (greedy): 0.9 * 0.551 - 1.502
    close(delta, [[-1.0061]])
    close(q.weight[0, :, 0], [0.634 - 0.1 * 1.0061 * 2, 0.234 - 0.1 * 1.0061])  # trace = x1


def test_sarsa_bootstraps_from_the_action_drawn_at_the_final_observation():
    q = q_unit(algorithm="sarsa")
    delta = end_of_episode(q, NO, YES, final_noise=EXPLORE_1)  # a_final = 1: Q = -0.3
    close(delta, [[-0.37]])  # 0.5 + 0.9 * -0.3 - 0.6
    close(q.weight[0, :, 0], [0.463, 0.063])
    # Watkins bootstraps from the maximum, whatever was drawn at s_final
    close(end_of_episode(q_unit(), NO, YES, final_noise=EXPLORE_1), [[1.34]])


@pytest.mark.parametrize("algorithm", ["watkins", "sarsa"])
def test_q_lambda_terminated_step_does_not_bootstrap_even_if_also_truncated(algorithm):
    for truncated in (NO, YES, None):
        q = q_unit(algorithm=algorithm)
        delta = end_of_episode(q, YES, truncated)
        close(delta, [[-0.1]])  # 0.5 - 0.6
        close(q.weight[0, :, 0], [0.49, 0.09])
        close(q.trace, torch.zeros(1, 2, 2))


@pytest.mark.parametrize("algorithm", ["watkins", "sarsa"])
def test_softmax_q_lambda_truncated_step(algorithm):
    q = q_unit(algorithm=algorithm, exploration="softmax", temperature=0.5)
    # s0: pi = softmax([1.2, 0.2]) = [0.731, 0.269]: u = 0.5 -> a0 = 0;
    # s_final: pi = softmax([3.2, -0.6]) = [0.978, 0.022]: u = 0.99 -> a_final = 1
    delta = end_of_episode(q, NO, YES, noise=F([[[0.5]]]), final_noise=F([[[0.99]]]))
    target = 1.6 if algorithm == "watkins" else -0.3
    close(delta, [[0.5 + 0.9 * target - 0.6]])  # 1.34 / -0.37
    close(q.trace, torch.zeros(1, 2, 2))


def test_act_final_leaves_the_caches_of_act_alone():
    q = q_unit()
    q.act(F([[1.0]]), noise=GREEDY)
    q.act(F([[2.0]]), noise=GREEDY)
    before = {k: v.clone() for k, v in q.state_dict().items()}
    q.act_final(F([[3.0]]), noise=EXPLORE_1)
    after = q.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_truncation_without_final_values_is_an_error():
    q = q_unit()
    q.act(F([[1.0]]), noise=GREEDY)
    q.act(F([[2.0]]), noise=GREEDY)
    with pytest.raises(RuntimeError, match=r"replicas \[0\] were truncated, but act_final"):
        q.learn(F([0.5]), NO, YES)
    q.learn(F([0.5]), NO, NO)  # no replica truncated: no final values needed


def test_td_critic_truncated_and_terminated_steps():
    def critic_step(terminated, truncated):
        critic = build_node(TDCritic(alpha=0.1, gamma=0.9, lam=0.8), 1)
        critic.weight.copy_(F([[0.5, 0.1]]))  # v(x) = 0.5 x + 0.1
        critic.act(F([[1.0]]))  # v(s0) = 0.6
        critic.act_final(F([[3.0]]))  # v(s_final) = 1.6
        critic.act(F([[2.0]]))  # v(s1) = 1.1
        return critic, critic.learn(F([1.0]), terminated, truncated)

    critic, delta = critic_step(NO, YES)
    close(delta, [1.84])  # 1 + 0.9 * 1.6 - 0.6  (terminated: 0.4; on into s1: 1.39)
    close(critic.weight, [[0.684, 0.284]])  # + 0.1 * 1.84 * [1, 1]
    close(critic.trace, [[0.0, 0.0]])
    critic, delta = critic_step(YES, YES)
    close(delta, [0.4])  # both flags: terminated
    close(critic.weight, [[0.54, 0.14]])
    close(critic.trace, [[0.0, 0.0]])
    critic, delta = critic_step(NO, NO)
    close(delta, [1.39])  # neither: the final pass is ignored
    close(critic.trace, [[0.72, 0.72]])


@pytest.mark.parametrize("truncated", [True, False])
def test_bernoulli_actor_clears_its_traces_on_truncation(truncated):
    actor = build_node(BernoulliActor(1, alpha=0.1, gamma=0.9, lam=0.5), 1)
    actor.weight.copy_(F([[[0.5, -0.5]]]))
    assert actor.act(F([[2.0]]), noise=F([[0.3]])).item() == 1  # p = sigmoid(0.5)
    actor.act_final(F([[-7.0]]), noise=F([[0.0]]))  # must not touch the cached p, a, x
    actor.act(F([[0.0]]), noise=F([[0.99]]))
    actor.learn(F([0.0]), NO, F([truncated]), td_error=F([2.0]))
    # score = (1 - 0.6224593) * [2, 1]; theta += 0.1 * 2 * score (the critic bootstraps)
    close(actor.weight[0, 0], [0.6510163, -0.4244919])
    trace = [0.0, 0.0] if truncated else [0.45 * 0.7550814, 0.45 * 0.3775407]
    close(actor.trace[0, 0], trace)


@pytest.mark.parametrize("ended", ["truncated", "terminated", "neither"])
def test_softmax_actor_clears_its_traces_at_either_end(ended):
    actor = build_node(SoftmaxActor(1, 3, alpha=0.5, gamma=0.9, lam=0.5), 0)
    actor.weight.copy_(F([[[[0.0], [1.0], [2.0]]]]))
    # pi = softmax([0, 1, 2]) = [0.0900306, 0.2447285, 0.6652410]: u = 0.2 -> a = 1
    assert actor.act(noise=F([[[0.2]]])).item() == 1
    actor.act_final(noise=F([[[0.0]]]))
    actor.act(noise=F([[[0.99]]]))
    actor.learn(F([0.0]), F([ended == "terminated"]), F([ended == "truncated"]), td_error=F([-1.0]))
    close(actor.weight[0, 0, :, 0], [0.0450153, 0.6223643, 2.3326205])
    score = torch.tensor([-0.0900306, 1 - 0.2447285, -0.6652410])
    trace = torch.zeros(3) if ended != "neither" else 0.45 * score
    close(actor.trace[0, 0, :, 0], trace)


# -- the network --------------------------------------------------------------------


def test_network_bootstraps_each_replica_by_how_its_episode_ended():
    """Replica 0 truncated, 1 terminated, 2 going on: the unit numbers above, side by side."""
    net = CoagentNetwork(
        {
            "q": Wire(QLambda(1, 2, alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.0), ["obs"]),
            "critic": Wire(TDCritic(alpha=0.1, gamma=0.9, lam=0.8), ["obs"]),
        },
        output="q",
        unused="allow",  # (the critic learns beside q, which does not read it)
        observation_space=spaces.Box(-5.0, 5.0, (1,)),
        batch_size=3,
    )
    net.nodes["q"].weight.copy_(F([[[0.5, -0.2], [0.1, 0.3]]]).expand(3, 2, 2))
    net.nodes["critic"].weight.copy_(F([[0.5, 0.1]]).expand(3, 2))
    net.act(torch.ones(3, 1))
    final = F([[3.0], [9.0], [9.0]])  # rows 1 and 2 are ignored
    net.act(torch.full((3, 1), 2.0), final_obs=final)
    signals = net.learn(torch.full((3,), 0.5), F([False, True, False]), F([True, False, False]))
    close(signals["q"], [[1.34], [-0.1], [0.89]])
    close(signals["critic"], [0.5 + 0.9 * 1.6 - 0.6, 0.5 - 0.6, 0.5 + 0.9 * 1.1 - 0.6])
    close(net.nodes["critic"].trace, [[0.0, 0.0], [0.0, 0.0], [0.72, 0.72]])


def test_final_pass_feeds_each_node_the_final_outputs_of_its_inputs():
    """An agent on a feature: its bootstrap reads the feature's output at s_final."""
    greedy = dict(alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.0, tie_break="first")
    net = CoagentNetwork(
        {
            "feature": Wire(QLambda(1, 2, **greedy), ["obs"]),
            "agent": Wire(QLambda(1, 2, **greedy), ["feature"]),
        },
        output="agent",
        observation_space=spaces.Box(-5.0, 5.0, (1,)),
    )
    net.nodes["feature"].weight.copy_(F([[[-1.0, 1.0], [0.0, 0.0]]]))  # f = 1 iff x > 0
    net.nodes["agent"].weight.copy_(F([[[2.0, 0.0], [0.5, 1.0]]]))  # Q(f) = [2f + 0.5, 1]
    net.act(F([[1.0]]))  # f = 1, agent: Q = [2.5, 1] -> a0 = 0
    net.act(F([[1.0]]), final_obs=F([[-1.0]]))  # s_final: f = 0, Q = [0.5, 1]
    signals = net.learn(F([0.5]), NO, YES)
    # agent: 0.5 + 0.9 * max(0.5, 1) - 2.5 = -1.1 (from s1's features: 0.25; terminated: -2)
    close(signals["agent"], [[-1.1]])
    # feature: Q_f(s0, 1) = 1; at s_final max(Q_f(-1, .)) = max(1, -1) = 1: 0.5 + 0.9 - 1
    close(signals["feature"], [[0.4]])


def test_a_nested_network_bootstraps_as_the_same_network_flat():
    greedy = dict(alpha=0.1, gamma=0.9, lam=0.8, epsilon=0.0, tie_break="first")

    def features():
        return QLambda(4, 2, init_std=1.0, **greedy)

    box = spaces.Box(-1.0, 1.0, (2,))
    flat = CoagentNetwork(
        {"f": Wire(features(), ["obs"]), "agent": Wire(QLambda(1, 3, **greedy), ["f"])},
        output="agent",
        observation_space=box,
        batch_size=2,
    )
    inner = CoagentNetwork({"f": Wire(features(), ["obs"])}, output="f")
    nested = CoagentNetwork(
        {"inner": Wire(inner, ["obs"]), "agent": Wire(QLambda(1, 3, **greedy), ["inner"])},
        output="agent",
        observation_space=box,
        batch_size=2,
    )
    inner.nodes["f"].load_state_dict(flat.nodes["f"].state_dict())
    nested.nodes["agent"].load_state_dict(flat.nodes["agent"].state_dict())
    g = torch.Generator().manual_seed(0)
    for net in (flat, nested):
        net.act(torch.zeros(2, 2))
    for step in range(12):
        obs, final = (torch.rand(2, 2, generator=g) * 2 - 1 for _ in range(2))
        truncated = F([step % 3 == 0, step % 4 == 0])
        out = [net.act(obs, final_obs=final if truncated.any() else None) for net in (flat, nested)]
        assert torch.equal(out[0], out[1])
        signals = [net.learn(torch.ones(2), F([False, False]), truncated) for net in (flat, nested)]
        torch.testing.assert_close(signals[1]["agent"], signals[0]["agent"])
        torch.testing.assert_close(signals[1]["inner.f"], signals[0]["f"])


def _one_q_network() -> CoagentNetwork:
    """One Q(lambda) unit on a 1-D observation, two replicas."""
    return CoagentNetwork(
        {"q": Wire(QLambda(1, 2), ["obs"])},
        output="q",
        observation_space=spaces.Box(-1.0, 1.0, (1,)),
        batch_size=2,
    )


def test_network_truncation_without_final_obs_is_an_error():
    net = _one_q_network()
    net.act(torch.zeros(2, 1))
    net.act(torch.zeros(2, 1))
    with pytest.raises(RuntimeError, match=r"replicas \[1\] were truncated.*final_obs"):
        net.learn(torch.zeros(2), F([False, False]), F([False, True]))
    net.learn(torch.zeros(2), F([False, False]), F([False, False]))
    with pytest.raises(ValueError, match="final_obs must have the shape of obs"):
        net.act(torch.zeros(2, 1), final_obs=torch.zeros(1, 1))


def test_act_learn_truncation_without_final_obs_is_the_same_error_after_the_act():
    net = _one_q_network()
    net.act(torch.zeros(2, 1))
    reward, terminated = torch.zeros(2), F([False, False])
    net.act_learn(torch.zeros(2, 1), reward, terminated, F([False, False]))  # nothing cut
    acts = net._acts
    with pytest.raises(RuntimeError, match=r"replicas \[1\] were truncated.*final_obs"):
        net.act_learn(torch.zeros(2, 1), reward, terminated, F([False, True]))
    assert net._acts == acts + 1  # the act was made, as act() then learn() would make it


def test_multiplexed_network_runs_a_final_pass_without_disturbing_credit():
    net = CoagentNetwork(
        {
            "critic": Wire(TDCritic(), ["obs"]),
            "agent": Wire(QLambda(1, 2), ["obs"]),
            "primitives": Wire(BernoulliActor((2, 3), state_independent=True), critic="critic"),
            "action": Wire(Multiplexer(), ["agent", "primitives"]),
        },
        output="action",
        observation_space=spaces.Box(-1.0, 1.0, (2,)),
        batch_size=2,
    )
    net.act(torch.zeros(2, 2))
    selection = net.nodes["action"].selection_cur.clone()
    net.act(torch.zeros(2, 2), final_obs=torch.ones(2, 2))
    assert torch.equal(net.nodes["action"].selection_prev, selection)
    net.learn(torch.zeros(2), F([False, False]), F([True, False]))
    assert net.nodes["primitives"].trace[0].abs().sum() == 0  # cleared where truncated


# -- the baselines --------------------------------------------------------------------


def test_ks_scores_a_truncated_episode_by_its_return_so_far():
    for terminated, truncated in ((False, True), (True, False), (True, True)):
        learner = KohlStone(basis="polynomial:0", t=100)
        learner.setup(spaces.Box(0.0, 1.0, (1,)), spaces.MultiBinary(1), batch_size=1)
        learner.act(torch.ones(1, 1))
        learner.signs.fill_(1)
        for step, reward in enumerate([1.0, 2.0, 4.0]):
            learner.act(torch.ones(1, 1), final_obs=torch.zeros(1, 1) if step == 2 else None)
            last = step == 2
            learner.learn(F([reward]), F([terminated and last]), F([truncated and last]))
            assert learner.group_count.sum() == (1 if last else 0)
        assert learner.group_sum[0, 2, 0].item() == 7.0  # the + group, scored 1 + 2 + 4


def test_nac_statistics_with_a_truncated_and_a_terminated_step():
    gamma, lam = 0.9, 0.7
    theta = [[0.3, -0.5], [-0.2, 0.4]]  # two units over phi(s) = [1, s / 2]
    learner = NaturalActorCritic(basis="identity", gamma=gamma, lam=lam, update_every=100)
    learner.setup(spaces.Box(0.0, 2.0, (1,)), spaces.MultiBinary(2), dtype=torch.float64)
    learner.policy.weight.copy_(torch.tensor([theta], dtype=torch.float64))
    # s0 -> s1; s1 ends its episode by the time limit at s_final = 1.6, s2 starts the
    # next one; s2 -> s3 terminal (s4 starts another); s4 -> s5 goes on
    states = [0.4, 1.2, 2.0, 0.0, 1.0, 0.6]
    actions = [[1, 0], [0, 1], [1, 1], [0, 0], [1, 0], [0, 0]]
    rewards = [1.0, -0.5, 2.0, 0.3, 0.7]
    ends = [None, "truncated", None, "terminated", None]
    s_final = 1.6

    def phi(s):
        return [1.0, s / 2.0]

    def phi_hat(s, a):
        f, psi = phi(s), []
        for j in range(2):
            p = 1 / (1 + math.exp(-sum(t * x for t, x in zip(theta[j], f, strict=True))))
            psi += [(a[j] - p) * x for x in f]
        return f + psi

    D = 6
    z, A, b = [0.0] * D, [[0.0] * D for _ in range(D)], [0.0] * D
    for t in range(5):
        now = phi_hat(states[t], actions[t])
        nxt = {None: phi(states[t + 1]), "truncated": phi(s_final), "terminated": [0.0, 0.0]}
        nxt = nxt[ends[t]] + [0.0] * 4
        z = [gamma * lam * zi + xi for zi, xi in zip(z, now, strict=True)]
        for i in range(D):
            for k in range(D):
                A[i][k] += z[i] * (now[k] - gamma * nxt[k])
            b[i] += z[i] * rewards[t]
        if ends[t]:
            z = [0.0] * D

    def force(a):
        return torch.tensor([[0.0 if x else 1.0 for x in a]], dtype=torch.float64)

    def obs(s):
        return torch.tensor([[s]], dtype=torch.float64)

    learner.act(obs(states[0]), noise=force(actions[0]))
    for t in range(5):
        final = obs(s_final) if ends[t] == "truncated" else None
        learner.act(obs(states[t + 1]), final_obs=final, noise=force(actions[t + 1]))
        kind = ends[t]
        learner.learn(F([rewards[t]], dtype=torch.float64), F([kind == "terminated"]),
                      F([kind == "truncated"]))  # fmt: skip
    learner.flush()
    torch.testing.assert_close(learner.A[0], F(A, dtype=torch.float64), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(learner.b[0], F(b, dtype=torch.float64), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(learner.z[0], F(z, dtype=torch.float64), rtol=1e-12, atol=1e-12)


# -- behaviour: a time limit on a task that never ends ---------------------------------


class Forever(gym.Env):
    """A constant observation, reward 1 for either action, never terminal."""

    observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.full(1, 0.5, np.float32), {}

    def step(self, action):
        return np.full(1, 0.5, np.float32), 1.0, False, False, {}


gym.register("coagents-tests/Forever-v0", entry_point=Forever, max_episode_steps=10)


def td_errors_on_forever(bootstrap: bool, steps: int = 3000) -> torch.Tensor:
    """|TD errors| of a Q(lambda) agent over ``steps`` on ``Forever`` with a 10-step limit."""
    env = make_vector_env("coagents-tests/Forever-v0", 2)
    net = CoagentNetwork(
        {"q": Wire(QLambda(1, 2, alpha=0.1, gamma=0.9, lam=0.5, normalize_step=True), ["obs"])},
        output="q",
    ).setup(env.single_observation_space, env.single_action_space, batch_size=2)
    action = net.act(env.reset(seed=0))
    errors = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(action)
        if bootstrap:
            action = net.act(obs, final_obs=info["final_obs"] if truncated.any() else None)
            signals = net.learn(reward, terminated, truncated)
        else:  # the old reading: a time limit is a terminal state
            action = net.act(obs)
            signals = net.learn(reward, terminated | truncated, None)
        errors.append(signals["q"].abs().max())
    env.close()
    return torch.stack(errors), net


def test_a_time_limit_is_not_a_terminal_state():
    errors, net = td_errors_on_forever(bootstrap=True)
    # Q -> 1 / (1 - gamma) = 10 for both actions, and every TD error vanishes
    assert errors[-200:].max() < 0.05  # (measured: 0.022)
    q = net.nodes["q"].q_values(torch.tensor([[0.5, 1.0]]).expand(2, 2))
    assert (q - 10.0).abs().max() < 0.1
    # treated as termination, the values cannot settle: the same observation is
    # followed by 1 + gamma Q (mid-episode) and by 1 (at the limit)
    # (measured: every |TD error| of the last 200 steps is above 0.46, about 4.3 at the
    # limit; 0.4 leaves a margin and is still 8x the 0.05 above)
    wrong, _ = td_errors_on_forever(bootstrap=False)
    assert wrong[-200:].min() > 0.4
