"""FiniteMDP validation (clear errors naming the array and index), generator and terminals."""

import re

import pytest
import torch

from coagents.comdp import (
    FiniteMDP,
    augmented_mdp,
    conjugate_mdp,
    discounted_state_distribution,
    evaluate_policy,
    random_mdp,
    value_iteration,
)

pytestmark = pytest.mark.usefixtures("single_threaded_torch")


def small_parts():
    """A valid 3-state, 2-action MDP as raw tensors (P, R, d0)."""
    P = torch.zeros(3, 2, 3, dtype=torch.float64)
    P[0, 0, 1] = P[0, 1, 2] = 1.0
    P[1, 0, 0], P[1, 0, 2] = 0.5, 0.5
    P[1, 1, 1] = 1.0
    P[2, :, 2] = 1.0
    R = torch.arange(18, dtype=torch.float64).reshape(3, 2, 3) / 10
    d0 = torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64)
    return P, R, d0


def raises(match, **changes):
    P, R, d0 = small_parts()
    kwargs = {"P": P, "R": R, "d0": d0, "gamma": 0.9} | changes
    with pytest.raises(ValueError, match=re.escape(match)):
        FiniteMDP(**kwargs)


def test_valid_mdp_is_float64_and_accepts_lists():
    P, R, d0 = small_parts()
    mdp = FiniteMDP(P.tolist(), R.tolist(), d0.tolist(), 0.9)
    assert mdp.P.dtype == mdp.R.dtype == mdp.d0.dtype == torch.float64
    assert (mdp.n_states, mdp.n_actions) == (3, 2)
    assert not mdp.terminal.any()


def test_row_not_summing_to_one_names_the_row():
    P, _, _ = small_parts()
    P[1, 0, 2] = 0.4
    raises("P[1, 0, :] (s=1, a=0) sums to 0.9; it must sum to 1 (within 1e-09)", P=P)


def test_negative_probability_names_the_entry():
    P, _, _ = small_parts()
    P[1, 0, 0], P[1, 0, 2] = -0.1, 1.1
    raises("P[1, 0, 0] (s=1, a=0, s'=0) = -0.1 is negative", P=P)


def test_nan_is_rejected():
    _, R, _ = small_parts()
    R[2, 1, 0] = float("nan")
    raises("R[2, 1, 0] = nan is not finite", R=R)


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("P", torch.ones(3, 2) / 2, "P must have shape [S, A, S], got [3, 2]"),
        ("P", torch.ones(3, 2, 4) / 4, "P must have shape [S, A, S], got [3, 2, 4]"),
        ("R", torch.zeros(3, 2, 2), "R must have shape [S, A, S] = [3, 2, 3], got [3, 2, 2]"),
        ("d0", torch.ones(4) / 4, "d0 must have shape [S] = [3], got [4]"),
        ("terminal", torch.zeros(2, dtype=torch.bool), "terminal must have shape [S] = [3]"),
        ("terminal", torch.zeros(3), "terminal must be a bool tensor"),
    ],
)
def test_mismatched_shapes(name, value, message):
    raises(message, **{name: value})


def test_bad_initial_distribution():
    raises("d0[:] sums to 0.6", d0=torch.tensor([0.3, 0.3, 0.0]))
    raises("d0[1] (s=1) = -0.5 is negative", d0=torch.tensor([1.5, -0.5, 0.0]))


@pytest.mark.parametrize("gamma", [1.0, -0.1, 1.5])
def test_gamma_out_of_range(gamma):
    raises(f"gamma must be in [0, 1), got {gamma}", gamma=gamma)


def test_reward_distribution_checks():
    P, R, d0 = small_parts()
    values = torch.tensor([0.0, 1.0])
    probs = torch.full((3, 2, 3, 2), 0.5, dtype=torch.float64)
    mdp = FiniteMDP.from_reward_distribution(P, values, probs, d0, 0.9)
    assert torch.allclose(mdp.R, torch.full((3, 2, 3), 0.5, dtype=torch.float64))
    with pytest.raises(ValueError, match=re.escape("R[0, 0, 0] = 0 but the mean")):
        FiniteMDP(P, torch.zeros(3, 2, 3), d0, 0.9, reward_values=values, reward_probs=probs)
    with pytest.raises(ValueError, match="must be given together"):
        FiniteMDP(P, R, d0, 0.9, reward_values=values)
    bad = probs.clone()
    bad[2, 1, 0, 0] = 0.2
    with pytest.raises(
        ValueError, match=re.escape("reward_probs[2, 1, 0, :] (s=2, a=1, s'=0) sums to 0.7")
    ):
        FiniteMDP.from_reward_distribution(P, values, bad, d0, 0.9)
    with pytest.raises(ValueError, match=re.escape("reward_probs must have shape [S, A, S, K]")):
        FiniteMDP.from_reward_distribution(P, values, probs[..., :1], d0, 0.9)


def test_policy_arguments_are_validated():
    mdp = random_mdp(4, 2, seed=0)
    bad_pi = torch.full((4, 3, 2), 0.5, dtype=torch.float64)
    bad_pi[1, 2] = torch.tensor([0.5, 0.6])
    with pytest.raises(ValueError, match=re.escape("pi[1, 2, :] (s=1, u=2) sums to 1.1")):
        conjugate_mdp(mdp, bad_pi)
    with pytest.raises(
        ValueError, match=re.escape("pi must have shape [S, U, A] = [4, U, 2], got [4, 3, 3]")
    ):
        conjugate_mdp(mdp, torch.full((4, 3, 3), 1 / 3))
    with pytest.raises(
        ValueError, match=re.escape("f must have shape [S, U] = [4, U], got [3, 2]")
    ):
        augmented_mdp(mdp, torch.full((3, 2), 0.5))
    with pytest.raises(ValueError, match=re.escape("f[0, 0] (s=0, u=0) = -1 is negative")):
        augmented_mdp(mdp, torch.tensor([[-1.0, 2.0]] * 4))
    with pytest.raises(ValueError, match=re.escape("policy must have shape [..., S, A]")):
        evaluate_policy(mdp, torch.full((4, 3), 1 / 3))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_mdp_is_valid_sparse_and_reproducible(seed):
    a = random_mdp(6, 3, branching=2, n_terminal=2, n_reward_values=3, seed=seed)
    b = random_mdp(6, 3, branching=2, n_terminal=2, n_reward_values=3, seed=seed)
    assert torch.equal(a.P, b.P) and torch.equal(a.R, b.R) and torch.equal(a.d0, b.d0)
    assert a.terminal.tolist() == [False] * 4 + [True] * 2
    assert ((a.P[:4] > 0).sum(-1) == 2).all()
    assert (a.d0[4:] == 0).all()
    assert torch.allclose(a.reward_probs @ a.reward_values, a.R, atol=1e-12)
    assert not torch.equal(a.P, random_mdp(6, 3, branching=2, n_terminal=2, seed=seed + 1).P)


def test_terminal_rows_are_ignored_and_terminal_values_are_zero():
    mdp = random_mdp(5, 2, n_terminal=1, seed=3)
    P, R = mdp.P.clone(), mdp.R.clone()
    P[4] = 0.0
    P[4, :, 0] = 1.0  # a terminal row that is not a self-loop, with large rewards
    R[4] = 100.0
    other = FiniteMDP(P, R, mdp.d0, mdp.gamma, mdp.terminal)
    policy = torch.full((5, 2), 0.5, dtype=torch.float64)
    V = evaluate_policy(mdp, policy)
    assert V[4] == 0.0
    assert torch.allclose(V, evaluate_policy(other, policy), atol=1e-12, rtol=0)
    assert torch.allclose(value_iteration(mdp)[0], value_iteration(other)[0], atol=1e-12, rtol=0)
    d = discounted_state_distribution(mdp, policy)
    assert torch.allclose(d, discounted_state_distribution(other, policy), atol=1e-12, rtol=0)
    assert d.sum().item() == pytest.approx(1 / (1 - mdp.gamma), abs=1e-9)
