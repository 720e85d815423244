"""The worked example of docs/new_unit.md, examples/expected_sarsa.py, tested as a new
unit kind needs: its rule by hand, vectorisation over units and replicas, learning a
known answer, and its place in a network (wiring, greedy mode, state, truncation).
"""

from __future__ import annotations

import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from gymnasium import spaces

from coagents.hyper import LogUniform, Uniform
from coagents.network import CoagentNetwork, Wire
from coagents.units import TDCritic
from tests.helpers import build_node, load_replica
from tests.toy_envs import Chain, run

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "expected_sarsa", ROOT / "examples/expected_sarsa.py"
)
example = importlib.util.module_from_spec(_spec)
sys.modules["expected_sarsa"] = example  # (so that copies and pickles find the class)
_spec.loader.exec_module(example)
ExpectedSarsa = example.ExpectedSarsa

F = torch.tensor
NO, YES = F([False]), F([True])
GREEDY = F([[0.9]])  # a draw above epsilon: no exploration


def close(actual, expected):
    torch.testing.assert_close(
        actual, torch.as_tensor(expected, dtype=actual.dtype), atol=1e-6, rtol=0
    )


def unit(**kw):
    kw = dict(alpha=0.5, gamma=0.9, epsilon=0.2) | kw
    u = build_node(ExpectedSarsa(1, 2, **kw), 1)
    # Q(s, 0) = 0.5 x1 + 0.1, Q(s, 1) = -0.2 x1 + 0.3   (weight is [B, n, A, D])
    u.weight.copy_(F([[[[0.5, 0.1], [-0.2, 0.3]]]]))
    return u


# -- the rule, by hand ------------------------------------------------------------------


@pytest.mark.parametrize("second_draw", [0.9, 0.15])
def test_the_target_is_the_expected_value_whatever_is_drawn_at_s_next(second_draw):
    u = unit()
    assert u.act(F([[1.0]]), noise=GREEDY).item() == 0  # Q(s0) = [0.6, 0.1]
    # Q(s1) = [1.1, -0.1]; the draw 0.15 < epsilon explores: floor(0.15 / 0.2 * 2) = 1
    a1 = u.act(F([[2.0]]), noise=F([[second_draw]]))
    assert a1.item() == (0 if second_draw == 0.9 else 1)
    delta = u.learn(F([0.5]), NO)
    # V(s1) = 0.2 * mean(1.1, -0.1) + 0.8 * 1.1 = 0.98, whichever action was drawn
    # (Sarsa would use Q(s1, a1): -0.1 after the exploratory draw)
    close(delta, [[0.5 + 0.9 * 0.98 - 0.6]])  # 0.782
    # w[a0 = 0] += alpha * delta * x0 = 0.5 * 0.782 * [1, 1]; w[1] unchanged
    close(u.weight[0, 0, 0], [0.5 + 0.391, 0.1 + 0.391])
    close(u.weight[0, 0, 1], [-0.2, 0.3])


def test_no_bootstrap_at_a_terminal_state():
    u = unit()
    u.act(F([[1.0]]), noise=GREEDY)
    u.act(F([[2.0]]), noise=GREEDY)
    close(u.learn(F([0.5]), YES), [[-0.1]])  # 0.5 - Q(s0, 0) = 0.5 - 0.6
    close(u.weight[0, 0, 0], [0.45, 0.05])


def test_a_truncated_episode_bootstraps_from_its_final_input():
    u = unit()
    u.act(F([[1.0]]), noise=GREEDY)
    u.act_final(F([[3.0]]), noise=GREEDY)  # Q(s_f) = [1.6, -0.3]: V = 0.2 * 0.65 + 0.8 * 1.6
    u.act(F([[2.0]]), noise=GREEDY)  # the next episode's first input: not bootstrapped from
    delta = u.learn(F([0.5]), NO, YES)
    close(delta, [[0.5 + 0.9 * 1.41 - 0.6]])  # 1.169
    u.act(F([[1.0]]), noise=GREEDY)
    with pytest.raises(RuntimeError, match="truncated but act_final\\(\\) gave no value"):
        u.learn(F([0.5]), NO, YES)


def test_normalised_step_gates_and_masks():
    u = unit(normalize_step=True)
    u.act(F([[2.0]]), noise=GREEDY)  # x0 = [2, 1], |x0|^2 = 5; Q(s0) = [1.1, -0.1]
    u.act(F([[1.0]]), noise=GREEDY)  # Q(s1) = [0.6, 0.1]: V = 0.2 * 0.35 + 0.8 * 0.6 = 0.55
    delta = u.learn(F([1.0]), NO)
    close(delta, [[1.0 + 0.9 * 0.55 - 1.1]])  # 0.395
    close(u.weight[0, 0, 0], [0.5 + 0.5 / 5 * 0.395 * 2, 0.1 + 0.5 / 5 * 0.395])
    for blocked in (dict(active=F([[False]])), dict(mask=NO)):
        before = u.weight.clone()
        u.act(F([[1.0]]), noise=GREEDY)
        u.learn(F([1.0]), NO, **blocked)
        assert torch.equal(u.weight, before), blocked


def test_greedy_mode_takes_the_first_best_action_and_changes_nothing():
    u = unit()
    u.act(F([[1.0]]), noise=GREEDY)
    before = {k: v.clone() for k, v in u.state_dict().items()}
    u.eval()
    assert u.act(F([[-1.0]])).item() == 1  # Q = [-0.4, 0.5]
    assert u.act(F([[2.0 / 7.0]])).item() == 0  # Q = [0.2429, 0.2429]: a tie, the first
    assert all(torch.equal(v, u.state_dict()[k]) for k, v in before.items())
    with pytest.raises(RuntimeError, match="greedy \\(eval\\) mode"):
        u.learn(F([0.0]), NO)


# -- vectorisation --------------------------------------------------------------------

B, N, D, STEPS = 3, 4, 5, 30


def population(n):
    return ExpectedSarsa(
        n, 3, alpha=LogUniform(0.01, 0.5), gamma=Uniform(0.5, 1.0), epsilon=Uniform(0.0, 0.5)
    )


def transitions(seed, noise_shape):
    g = torch.Generator().manual_seed(seed)
    for _ in range(STEPS):
        yield dict(
            x=torch.rand(B, D, generator=g) * 2 - 1,
            noise=torch.rand(noise_shape, generator=g),
            reward=torch.randn(B, generator=g),
            done=torch.rand(B, generator=g) < 0.15,
            active=torch.rand(B, N, generator=g) < 0.7,
            mask=torch.rand(B, generator=g) < 0.9,
        )


def start_random(node, seed):
    node.weight.copy_(torch.randn(node.weight.shape, generator=torch.Generator().manual_seed(seed)))
    return node


def test_a_population_equals_its_units_stepped_one_by_one():
    pop = start_random(build_node(population(N), D, batch_size=B, seed=1), 0)
    singles = [build_node(population(1), D, batch_size=B, seed=2) for _ in range(N)]
    for i, single in enumerate(singles):
        for name in ("weight", "alpha", "gamma", "epsilon"):
            getattr(single, name).copy_(getattr(pop, name)[:, i : i + 1])
    for step in transitions(3, pop.noise_shape()):
        out = pop.act(step["x"], noise=step["noise"])
        kw = dict(mask=step["mask"])
        delta = pop.learn(step["reward"], step["done"], active=step["active"], **kw)
        for i, single in enumerate(singles):
            assert torch.equal(
                out[:, i : i + 1], single.act(step["x"], noise=step["noise"][:, [i]])
            )
            one = single.learn(step["reward"], step["done"], active=step["active"][:, [i]], **kw)
            torch.testing.assert_close(delta[:, i : i + 1], one, atol=1e-6, rtol=0)
    for i, single in enumerate(singles):
        torch.testing.assert_close(pop.weight[:, i : i + 1], single.weight, atol=1e-6, rtol=1e-6)


def test_batched_replicas_equal_separate_runs():
    batched = start_random(build_node(population(N), D, batch_size=B, seed=4), 1)
    runs = [build_node(population(N), D, batch_size=1, seed=5) for _ in range(B)]
    for b, single in enumerate(runs):
        load_replica(single, batched, b)
    for step in transitions(6, batched.noise_shape()):
        out = batched.act(step["x"], noise=step["noise"])
        delta = batched.learn(
            step["reward"], step["done"], active=step["active"], mask=step["mask"]
        )
        for b, single in enumerate(runs):
            sl = slice(b, b + 1)
            assert torch.equal(out[sl], single.act(step["x"][sl], noise=step["noise"][sl]))
            one = single.learn(
                step["reward"][sl],
                step["done"][sl],
                active=step["active"][sl],
                mask=step["mask"][sl],
            )
            torch.testing.assert_close(delta[sl], one, atol=1e-6, rtol=0)
    for b, single in enumerate(runs):
        for key, value in single.state_dict().items():
            torch.testing.assert_close(batched.state_dict()[key][b : b + 1], value, msg=key)


# -- learning -------------------------------------------------------------------------


def chain_values(epsilon: float, gamma: float, n: int = 6) -> torch.Tensor:
    """Exact Q^pi ``[n - 1, 2]`` of the epsilon-greedy policy around "right" on the chain."""
    pi = torch.tensor([epsilon / 2, 1 - epsilon / 2], dtype=torch.float64)  # left, right
    m = n - 1  # states 0..n-2 (reaching n-1 pays 1 and ends the episode)
    A, b = torch.eye(2 * m, dtype=torch.float64), torch.zeros(2 * m, dtype=torch.float64)
    for s in range(m):
        for a, s_next in ((0, max(s - 1, 0)), (1, s + 1)):
            if s_next == n - 1:
                b[2 * s + a] = 1.0
                continue
            for a_next in range(2):
                A[2 * s + a, 2 * s_next + a_next] -= gamma * pi[a_next]
    return torch.linalg.solve(A, b).view(m, 2)


@pytest.fixture
def one_thread():
    """Small tensors: torch's default threads make this test ~15x slower on a busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.usefixtures("one_thread")
def test_expected_sarsa_learns_the_exact_values_of_its_policy_on_a_chain():
    """One-hot inputs (tabular), a deterministic chain: the expected target has no
    noise, so the values converge to Q^pi of the epsilon-greedy policy itself.

    epsilon = 0.5 so that the walk finds the goal from zero (tied, "left"-first)
    values. Seeds 0-7 (8 replicas each): the largest error over all replicas is
    below 4e-7 after 2500 steps (after 2000: up to 3.4e-6; 1000: up to 0.8, a
    replica still searching); 1e-4 leaves a wide margin at 2500.
    """
    env = Chain(8, n=5)
    node = ExpectedSarsa(1, 2, alpha=0.5, gamma=0.9, epsilon=0.5, bias=False)
    net = CoagentNetwork({"q": Wire(node, ["obs"])}, output="q")
    net.setup(env.observation_space, spaces.Discrete(2), batch_size=8, seed=0)
    run(net, env, 2500)
    learned = node.weight[:, 0, :, :4].transpose(1, 2)  # [B, state, action]: w = Q
    exact = chain_values(0.5, 0.9, n=5).to(learned.dtype)
    assert (learned[:, :, 1] > learned[:, :, 0]).all()  # "right" is greedy everywhere
    torch.testing.assert_close(learned, exact.expand_as(learned), atol=1e-4, rtol=0)
    # the values of the exploring policy, not the greedy ones (Q*(0, right) = 0.9^3 = 0.729)
    assert exact[0, 1] == pytest.approx(0.58023, abs=1e-5)


# -- in a network -----------------------------------------------------------------------


def test_the_demo_network_steps_on_cartpole_and_its_trials_can_be_taken_out():
    from coagents.vector_env import make_vector_env

    env = make_vector_env("CartPole-v1", 3)
    net = example.build_network().setup(
        env.single_observation_space, env.single_action_space, batch_size=3
    )
    action = net.act(env.reset(seed=0))
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(action.view(-1))
        action = net.act(obs, final_obs=info["final_obs"] if truncated.any() else None)
        signals = net.learn(reward, terminated, truncated)
    assert action.shape == (3, 1) and signals["agent"].shape == (3, 1)
    one = net.select_trials([2]).eval()
    obs = torch.rand(1, 4) * 0.1
    assert torch.equal(one.act(obs), net.eval().act(obs.expand(3, 4))[2:])
    # it makes its own TD error: wiring it to a critic is an error that says so
    critic = Wire(TDCritic(), ["obs"])
    with pytest.raises(ValueError, match="computes its own learning signal"):
        CoagentNetwork({"c": critic, "q": Wire(ExpectedSarsa(), ["obs"], "c")}, output="q")


@pytest.mark.slow
def test_the_demo_learns_cartpole():
    """Seeds 0, 1, 2 (4 trials x 60 episodes): mean length 9.9, 10.2, 20.7 over episodes
    1-10 and 379, 207, 258 over episodes 51-60 (an epsilon = 0.1 policy); random ~22."""
    result = subprocess.run(
        [sys.executable, "examples/expected_sarsa.py", "--episodes", "60"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    lengths = [float(v) for v in re.findall(r"mean length\s+([\d.]+)", result.stdout)]
    assert len(lengths) == 6 and lengths[-1] > 150 and lengths[-1] > 5 * lengths[0]
    assert not math.isnan(lengths[-1])
