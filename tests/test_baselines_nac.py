"""NAC with LSTD-Q(lambda) (coagents/baselines/nac.py): statistics, gradient, safety, learning."""

from __future__ import annotations

import math

import pytest
import torch
from gymnasium import spaces

from coagents.baselines import NaturalActorCritic, lstdq_solve
from envs import BatchedLidarRoom
from tests.test_baselines_ks import OneStepBandit
from tests.toy_envs import Chain, ShortCorridor, run

torch.set_num_threads(1)
F64 = torch.float64


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def force(action: list[int]) -> torch.Tensor:
    """Uniform draws that make the policy emit ``action`` (a = noise < p)."""
    return torch.tensor([[0.0 if a else 1.0 for a in action]], dtype=F64)


def test_the_lidar_room_system_is_1071_by_1071():
    room = BatchedLidarRoom(2, autoreset_mode="same_step")
    learner = NaturalActorCritic(update_every=5).setup(
        room.single_observation_space, room.single_action_space, batch_size=2
    )
    assert learner.n_stats == 1071 == 50 * 21 + 21
    assert learner.A.shape == (2, 1071, 1071) and learner.b.shape == (2, 1071)
    obs, _ = room.reset(seed=0)
    action = learner.act(obs)
    assert action.shape == (2, 50) and action.dtype == torch.long
    for _ in range(6):
        obs, reward, terminated, truncated, _ = room.step(action)
        action = learner.act(obs)
        signals = learner.learn(reward, terminated | truncated, None)
    assert learner.updates.tolist() == [1, 1]
    assert torch.isfinite(learner.policy.weight).all() and signals["td"].shape == (2,)


@pytest.mark.parametrize("trace", ["gamma_lambda", "lambda"])
def test_statistics_match_a_hand_computation(trace):
    gamma, lam = 0.9, 0.7
    theta = [[0.3, -0.5], [-0.2, 0.4]]  # two units over phi(s) = [1, s / 2]
    learner = NaturalActorCritic(
        basis="identity", gamma=gamma, lam=lam, trace=trace, flush_every=3, update_every=100
    )
    learner.setup(spaces.Box(0.0, 2.0, (1,)), spaces.MultiBinary(2), dtype=F64)
    learner.policy.weight.copy_(torch.tensor([theta], dtype=F64))
    states = [0.4, 1.2, 2.0, 0.0, 1.0]  # s_3 = 0.0 starts a new episode
    actions = [[1, 0], [0, 1], [1, 1], [0, 0], [1, 0]]
    rewards = [1.0, -0.5, 2.0, 0.3]
    dones = [False, False, True, False]

    # by hand: plain Python lists, no tensors
    def phi(s):
        return [1.0, s / 2.0]

    def phi_hat(s, a):
        f = phi(s)
        psi = []
        for j in range(2):
            p = sigmoid(sum(t * x for t, x in zip(theta[j], f, strict=True)))
            psi += [(a[j] - p) * x for x in f]
        return f + psi

    D = 6
    z, A, b = [0.0] * D, [[0.0] * D for _ in range(D)], [0.0] * D
    decay = gamma * lam if trace == "gamma_lambda" else lam
    for t in range(4):
        now = phi_hat(states[t], actions[t])
        nxt = [0.0] * D if dones[t] else phi(states[t + 1]) + [0.0] * 4
        z = [decay * zi + xi for zi, xi in zip(z, now, strict=True)]
        for i in range(D):
            for k in range(D):
                A[i][k] += z[i] * (now[k] - gamma * nxt[k])
            b[i] += z[i] * rewards[t]
        if dones[t]:
            z = [0.0] * D

    learner.act(torch.tensor([[states[0]]], dtype=F64), noise=force(actions[0]))
    for t in range(4):
        learner.act(torch.tensor([[states[t + 1]]], dtype=F64), noise=force(actions[t + 1]))
        learner.learn(torch.tensor([rewards[t]], dtype=F64), torch.tensor([dones[t]]), None)
        if t == 1:  # mid-episode the trace is the running sum
            assert learner.z.abs().sum() > 0
    assert int(learner.pending) == 1  # 3 terms went into A as one block, 1 waits
    learner.flush()
    torch.testing.assert_close(learner.A[0], torch.tensor(A, dtype=F64), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(learner.b[0], torch.tensor(b, dtype=F64), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(learner.z[0], torch.tensor(z, dtype=F64), rtol=1e-12, atol=1e-12)


def bandit_reward(a1: int, a2: int) -> float:
    return 2.0 * a1 - a2 + 0.5 * a1 * a2 + 0.3


def exact_return(theta: torch.Tensor) -> float:
    """J(theta) = sum_a pi(a) r(a) for two independent Bernoulli-logistic units."""
    p1, p2 = torch.sigmoid(theta).tolist()
    total = 0.0
    for a1 in (0, 1):
        for a2 in (0, 1):
            pi = (p1 if a1 else 1 - p1) * (p2 if a2 else 1 - p2)
            total += pi * bandit_reward(a1, a2)
    return total


def fed_bandit_learner(**kwargs) -> NaturalActorCritic:
    """A learner fed one-step episodes of a 2-unit bandit in exact proportion to pi.

    theta = (ln 3, 0): p = (3/4, 1/2), so the joint actions have probabilities
    3/8, 3/8, 1/8, 1/8: eight transitions in the counts 3, 3, 1, 1 are the
    expectation under pi, and the LSTD-Q solution is exact.
    """
    learner = NaturalActorCritic(basis="polynomial:0", **kwargs)
    learner.setup(spaces.Box(0.0, 1.0, (1,)), spaces.MultiBinary(2), dtype=F64)
    learner.policy.weight.copy_(torch.tensor([[[math.log(3.0)], [0.0]]], dtype=F64))
    batch = [(1, 1)] * 3 + [(1, 0)] * 3 + [(0, 1), (0, 0)]
    obs = torch.ones(1, 1, dtype=F64)
    learner.act(obs, noise=force(batch[0]))
    for i, (a1, a2) in enumerate(batch):
        following = batch[(i + 1) % len(batch)]
        learner.act(obs, noise=force(following))
        learner.learn(torch.tensor([bandit_reward(a1, a2)], dtype=F64), torch.tensor([True]), None)
    return learner


def test_natural_gradient_is_the_fisher_preconditioned_vanilla_gradient():
    learner = fed_bandit_learner(ridge=1e-12, update_every=1000)
    w = learner.natural_gradient().flatten()
    theta = torch.tensor([math.log(3.0), 0.0], dtype=F64)
    # the vanilla gradient, by central differences of the exact expected reward
    h = 1e-6
    grad = torch.tensor(
        [
            (exact_return(theta + h * e) - exact_return(theta - h * e)) / (2 * h)
            for e in torch.eye(2, dtype=F64)
        ],
        dtype=F64,
    )
    p = torch.sigmoid(theta)
    fisher = torch.diag(p * (1 - p))  # E[psi psi^T] of independent Bernoulli-logistic units
    natural = torch.linalg.solve(fisher, grad)
    torch.testing.assert_close(w, natural, rtol=1e-6, atol=1e-8)
    assert not torch.allclose(w, grad, rtol=0.05)  # preconditioning matters here
    # the state-value weight is the mean reward
    torch.testing.assert_close(learner.v[0, 0], torch.tensor(exact_return(theta), dtype=F64))


def test_policy_update_steps_along_w_and_forgets():
    reference = fed_bandit_learner(ridge=1e-12, update_every=1000)
    reference.flush()
    A, b = reference.A.clone(), reference.b.clone()
    w = reference.natural_gradient()
    before = reference.policy.weight.clone()
    updated = fed_bandit_learner(ridge=1e-12, update_every=8, alpha=0.5, beta=0.25)
    assert updated.updates.item() == 1 and updated.steps_since_update.item() == 0
    torch.testing.assert_close(updated.policy.weight, before + 0.5 * w)
    torch.testing.assert_close(updated.A, 0.25 * A)
    torch.testing.assert_close(updated.b, 0.25 * b)
    zero = fed_bandit_learner(update_every=8, beta=0.0)
    assert zero.A.abs().sum() == 0 and zero.b.abs().sum() == 0 and zero.z.abs().sum() == 0


def test_solve_is_safe_on_singular_and_broken_systems():
    A = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=F64)
    with pytest.raises(torch.linalg.LinAlgError):
        torch.linalg.solve(A, torch.tensor([2.0, 2.0], dtype=F64))  # what we must not do
    for ridge in (1e-9, 0.0):
        x = lstdq_solve(A, torch.tensor([2.0, 2.0], dtype=F64), ridge=ridge)
        torch.testing.assert_close(x, torch.tensor([1.0, 1.0], dtype=F64), atol=1e-6, rtol=0)
    zeros = torch.zeros(3, 3)
    assert lstdq_solve(zeros, torch.zeros(3)).tolist() == [0.0, 0.0, 0.0]
    assert lstdq_solve(zeros, torch.ones(3)).tolist() == [0.0, 0.0, 0.0]  # no information
    broken = torch.tensor([[1.0, math.nan], [0.0, math.inf]])
    assert lstdq_solve(broken, torch.ones(2)).tolist() == [0.0, 0.0]
    # a batch mixing singular, broken and regular systems: each handled on its own
    g = torch.Generator().manual_seed(0)
    regular = torch.randn(4, 4, generator=g, dtype=F64) + 4 * torch.eye(4, dtype=F64)
    rhs = torch.randn(4, generator=g, dtype=F64)
    batch = torch.stack([torch.zeros(4, 4, dtype=F64), regular, regular * math.nan])
    x = lstdq_solve(batch, rhs.expand(3, 4).clone(), ridge=1e-12)
    assert torch.isfinite(x).all() and x[0].abs().sum() == 0 and x[2].abs().sum() == 0
    torch.testing.assert_close(x[1], torch.linalg.solve(regular, rhs), rtol=1e-8, atol=1e-10)
    # the regularisation is relative: the answer does not depend on the system's scale
    for scale in (1e-8, 1e8):
        torch.testing.assert_close(
            lstdq_solve(regular * scale, rhs * scale), lstdq_solve(regular, rhs), rtol=1e-8, atol=0
        )
    assert lstdq_solve(regular.float(), rhs.float()).dtype == torch.float32


def test_a_degenerate_problem_updates_without_nan():
    """Constant observations make the identity features collinear: A is singular."""
    env = OneStepBandit(3, torch.tensor([1.0, -1.0, 0.5]))
    env.observation_space = spaces.Box(0.0, 1.0, (1,))
    learner = NaturalActorCritic(basis="identity", update_every=7, alpha=1.0)
    learner.setup(env.observation_space, env.action_space, batch_size=3)
    run(learner, env, 50)
    assert learner.updates.tolist() == [7, 7, 7]
    assert torch.isfinite(learner.policy.weight).all() and torch.isfinite(learner.w).all()
    # the first update saw a rank-deficient A (7 samples, 8 unknowns)
    assert learner.policy.weight.abs().sum() > 0


def test_learns_the_short_corridor():
    """Policy 'right with probability p': J(p) = (2p - 4) / (p (1 - p)), best p* = 0.586.

    Half the 32 replicas start at p = 0.15, half at p = 0.9 (J ~ -29 and -24). With
    lambda = 1 the critic regresses Monte Carlo returns, unbiased despite the aliased
    states. Over seeds 0-11 the final mean p was 0.573-0.591, every replica within
    [0.478, 0.692] and the mean J within [-11.742, -11.704] (J* = -11.657); the
    margins below make a chance failure very unlikely (the seed is fixed anyway).
    """
    B = 32
    env = ShortCorridor(B)
    learner = NaturalActorCritic(
        basis="polynomial:0", lam=1.0, gamma=1.0, alpha=0.01, update_every=50, beta=0.9
    )
    learner.setup(env.observation_space, env.action_space, batch_size=B, seed=0)
    start = [math.log(0.15 / 0.85)] * (B // 2) + [math.log(0.9 / 0.1)] * (B // 2)
    learner.policy.weight[:, 0, 0] = torch.tensor(start)
    run(learner, env, 6000)
    p = torch.sigmoid(learner.policy.weight.flatten())
    J = (2 * p - 4) / (p * (1 - p))
    assert 0.55 < p.mean() < 0.62, p
    assert ((p > 0.42) & (p < 0.75)).all(), p
    assert J.mean() > -11.9


def test_angle_test_updates_only_when_consecutive_estimates_agree():
    class NoisyBandit(OneStepBandit):
        def __init__(self, batch, c):
            super().__init__(batch, c)
            self.g = torch.Generator().manual_seed(0)

        def step(self, action):
            obs, reward, done = super().step(action)
            return obs, reward + torch.randn(self.batch, generator=self.g), done

    def learner_after(threshold: float) -> NaturalActorCritic:
        env = NoisyBandit(4, torch.tensor([1.0, -1.0]))
        learner = NaturalActorCritic(
            basis="polynomial:0", update="angle", angle_check_every=1000,
            angle_threshold=threshold, alpha=0.1, beta=1.0,
        )  # fmt: skip
        learner.setup(env.observation_space, env.action_space, batch_size=4)
        return run(learner, env, 3000)

    agreeing = learner_after(10.0)
    # check 1 stores an estimate; check 2 finds a small angle and updates; check 3 (1000
    # steps after the update) is a first estimate again
    assert agreeing.updates.tolist() == [1, 1, 1, 1]
    assert agreeing.has_check.all()
    strict = learner_after(1e-4)
    assert strict.updates.tolist() == [0, 0, 0, 0]
    assert (strict.last_angle > 1e-4).all() and (strict.last_angle < 10.0).all()


def test_batched_replicas_are_independent():
    """Three replicas in one learner evolve exactly as three single-replica learners."""

    def make(B):
        return NaturalActorCritic(basis="identity", update_every=20, flush_every=8).setup(
            Chain(1).observation_space, spaces.Discrete(2), batch_size=B, dtype=F64
        )

    g = torch.Generator().manual_seed(5)
    noise = torch.rand(80, 3, 1, generator=g, dtype=F64)
    batched, singles = make(3), [make(1) for _ in range(3)]
    env, envs = Chain(3), [Chain(1) for _ in range(3)]
    action = batched.act(env.reset(), noise=noise[0])
    actions = [s.act(e.reset(), noise=noise[0, i : i + 1]) for i, (s, e) in enumerate(
        zip(singles, envs, strict=True)
    )]  # fmt: skip
    for t in range(1, 80):
        obs, reward, done = env.step(action)
        action = batched.act(obs, noise=noise[t])
        batched.learn(reward, done, None)
        for i, (s, e) in enumerate(zip(singles, envs, strict=True)):
            o, r, d = e.step(actions[i])
            actions[i] = s.act(o, noise=noise[t, i : i + 1])
            s.learn(r, d, None)
            assert torch.equal(actions[i], action[i : i + 1])
    batched.flush()
    for i, s in enumerate(singles):
        s.flush()
        torch.testing.assert_close(batched.policy.weight[i], s.policy.weight[0])
        torch.testing.assert_close(batched.A[i], s.A[0])
    assert batched.updates.tolist() == [3, 3, 3]


def test_frozen_replicas_do_not_change():
    env = Chain(4)
    learner = NaturalActorCritic(basis="identity", update_every=10, flush_every=4).setup(
        env.observation_space, spaces.Discrete(2), batch_size=4
    )
    action = learner.act(env.reset())
    for _ in range(13):
        obs, reward, done = env.step(action)
        action = learner.act(obs)
        learner.learn(reward, done, None)
    learner.flush()
    frozen = torch.tensor([True, False, True, False])
    keys = ("z", "A", "b", "nodes.policy.weight", "steps_since_update", "updates")
    before = {k: learner.state_dict()[k].clone() for k in keys}
    for _ in range(25):
        obs, reward, done = env.step(action)
        action = learner.act(obs)
        learner.learn(reward, done, None, mask=~frozen)
    learner.flush()
    after = learner.state_dict()
    for key in keys:
        assert torch.equal(after[key][frozen], before[key][frozen]), key
        assert not torch.equal(after[key][~frozen], before[key][~frozen]), key


def test_state_dict_round_trip_continues_identically():
    def make():
        return NaturalActorCritic(basis="identity", update_every=40, flush_every=16).setup(
            Chain(1).observation_space, spaces.Discrete(2), batch_size=3, seed=7
        )

    env = Chain(3)
    learner = make()
    action = learner.act(env.reset())
    for _ in range(101):
        obs, reward, done = env.step(action)
        action = learner.act(obs)
        learner.learn(reward, done, None)
    assert int(learner.pending) > 0 and (learner.updates > 0).all()
    fresh = make()
    fresh.load_state_dict(learner.state_dict())
    twin = Chain(3)
    twin.state = env.state.clone()
    a1, a2 = action, action.clone()
    for _ in range(150):
        o1, r1, d1 = env.step(a1)
        o2, r2, d2 = twin.step(a2)
        a1, a2 = learner.act(o1), fresh.act(o2)
        s1, s2 = learner.learn(r1, d1, None), fresh.learn(r2, d2, None)
        assert torch.equal(a1, a2) and torch.equal(s1["td"], s2["td"])
    assert (learner.updates >= 6).all()
    for (k1, v1), (k2, v2) in zip(
        learner.state_dict().items(), fresh.state_dict().items(), strict=True
    ):
        assert k1 == k2
        if isinstance(v1, torch.Tensor):
            assert torch.equal(v1, v2), k1


@pytest.mark.parametrize(
    ("kwargs", "obs", "action", "error", "match"),
    [
        ({}, spaces.Discrete(3), spaces.MultiBinary(2), TypeError, "Box observation"),
        ({}, spaces.Box(0, 1, (1,)), spaces.Discrete(4), ValueError, "Discrete\\(2\\)"),
        ({"beta": 1.5}, spaces.Box(0, 1, (1,)), spaces.MultiBinary(2), ValueError, "beta"),
        ({"update": "angel"}, spaces.Box(0, 1, (1,)), spaces.MultiBinary(2), ValueError, "update"),
        ({"trace": "gamma"}, spaces.Box(0, 1, (1,)), spaces.MultiBinary(2), ValueError, "trace"),
        ({"update_every": 0}, spaces.Box(0, 1, (1,)), spaces.MultiBinary(2), ValueError, "int"),
        ({"ridge": -1.0}, spaces.Box(0, 1, (1,)), spaces.MultiBinary(2), ValueError, "ridge"),
    ],
)
def test_clear_errors(kwargs, obs, action, error, match):
    with pytest.raises(error, match=match):
        NaturalActorCritic(**kwargs).setup(obs, action)


def test_the_td_signal_by_hand_for_each_way_a_step_ends():
    """``learn`` returns r + gamma V(s') - Q(s, a) with the latest critic, V(s) = v.phi(s),
    Q(s, a) = v.phi(s) + w.psi(s, a), and V(s') by how the step ended.

    phi(s) = [1, s / 2]; theta = 0 so p = 1/2, and a = 1 gives psi = (1 - 1/2) phi(s).
    v = [0.5, -1], w = [2, 4], gamma = 0.9, r = 1; from s = 0.4: phi = [1, 0.2], psi =
    [0.5, 0.1], Q = (0.5 - 0.2) + (1.0 + 0.4) = 1.7. Replica 0 goes on to s' = 1.2:
    V(s') = 0.5 - 0.6 = -0.1, td = 1 - 0.09 - 1.7 = -0.79. Replica 1 terminates: V(s') = 0,
    td = -0.7. Replica 2 is cut by a time limit in s = 2.0 (its final observation; its obs
    1.2 already starts the next episode): V = 0.5 - 1 = -0.5, td = 1 - 0.45 - 1.7 = -1.15.
    """
    learner = NaturalActorCritic(basis="identity", gamma=0.9, update_every=100)
    learner.setup(spaces.Box(0.0, 2.0, (1,)), spaces.MultiBinary(1), batch_size=3, dtype=F64)
    learner.policy.weight.zero_()
    learner.v.copy_(torch.tensor([0.5, -1.0], dtype=F64).expand(3, 2))
    learner.w.copy_(torch.tensor([2.0, 4.0], dtype=F64).expand(3, 2))
    ones = torch.zeros(3, 1, dtype=F64)  # noise 0 < p: every action is 1
    learner.act(torch.full((3, 1), 0.4, dtype=F64), noise=ones)
    final = torch.tensor([[1.2], [1.2], [2.0]], dtype=F64)
    learner.act(torch.full((3, 1), 1.2, dtype=F64), final_obs=final, noise=ones)
    terminated = torch.tensor([False, True, False])
    truncated = torch.tensor([False, False, True])
    td = learner.learn(torch.ones(3, dtype=F64), terminated, truncated)["td"]
    torch.testing.assert_close(td, torch.tensor([-0.79, -0.7, -1.15], dtype=F64))


def test_the_ridge_is_relative_to_the_mean_diagonal_of_a_transposed_a():
    """A = diag(1, 2), b = [1, 1], ridge 0.1: A^T A = diag(1, 4), whose mean diagonal is
    2.5, so mu = 0.25 and x = (A^T A + mu I)^-1 A^T b = [1 / 1.25, 2 / 4.25]."""
    A = torch.diag(torch.tensor([1.0, 2.0], dtype=F64))
    x = lstdq_solve(A, torch.ones(2, dtype=F64), ridge=0.1)
    torch.testing.assert_close(x, torch.tensor([1 / 1.25, 2 / 4.25], dtype=F64))


def test_a_policy_update_mid_episode_keeps_beta_of_the_trace_too():
    """``z, A, b <- beta (z, A, b)`` on an update: two steps of one episode (no end, so the
    trace is not cleared), the update due at the second; its trace is beta times that of
    the same learner with no update due, fed the same states and actions."""

    def fed(update_every):
        learner = NaturalActorCritic(
            basis="identity", gamma=0.9, lam=0.7, beta=0.25, update_every=update_every
        )
        learner.setup(spaces.Box(0.0, 2.0, (1,)), spaces.MultiBinary(2), dtype=F64)
        for s, a in ((0.4, [1, 0]), (1.2, [0, 1]), (2.0, [1, 1])):
            learner.act(torch.tensor([[s]], dtype=F64), noise=force(a))
            if learner._acts > 1:
                learner.learn(torch.tensor([1.0], dtype=F64), torch.tensor([False]), None)
        return learner

    reference, updated = fed(1000), fed(2)
    assert updated.updates.item() == 1 and reference.updates.item() == 0
    assert reference.z.abs().sum() > 0
    torch.testing.assert_close(updated.z, 0.25 * reference.z, rtol=1e-12, atol=1e-12)
