"""The paper's appendix as numerical identities on random finite MDPs (float64, to ~1e-9).

"M" below always means the base MDP with both the agent (pi) and coagent (f)
acting: the dynamics of Expression 5. It is computed two independent ways,
through the augmented MDP M^A (marginalising u) and through the combined policy
sum_u f pi on M, and compared with the Conjugate MDP M^C under policy f.
"""

import itertools

import pytest
import torch

from coagents.comdp import (
    FiniteMDP,
    action_values,
    augmented_mdp,
    augmented_return,
    best_deterministic_coagent,
    best_deterministic_pair,
    best_pair_via_comdp,
    combined_policy,
    conjugate_mdp,
    conjugate_return,
    discounted_state_distribution,
    evaluate_policy,
    expected_return,
    joint_return,
    one_hot_policy,
    policy_dynamics,
    policy_iteration,
    random_mdp,
    softmax_policy,
    state_distributions,
    u_only_agent_policy,
    value_iteration,
)

pytestmark = pytest.mark.usefixtures("single_threaded_torch")


TOL = 1e-9

# (S, A, U, branching, n_terminal, n_reward_values, seed)
CASES = [
    (3, 2, 2, None, 0, 0, 0),
    (5, 3, 2, 2, 1, 0, 1),
    (6, 2, 3, 3, 1, 4, 2),
    (8, 4, 3, 2, 2, 0, 3),
    (12, 3, 4, 4, 1, 3, 4),
]


def setup(case, deterministic_agent=False):
    """A random MDP with a random stochastic coagent f and agent pi (optionally one-hot)."""
    S, A, U, branching, n_terminal, n_rewards, seed = case
    mdp = random_mdp(
        S, A, branching=branching, n_terminal=n_terminal, n_reward_values=n_rewards, seed=seed
    )
    gen = torch.Generator().manual_seed(100 + seed)
    theta = 2 * torch.randn(S, U, A, generator=gen, dtype=torch.float64)
    theta_c = 2 * torch.randn(S, U, generator=gen, dtype=torch.float64)
    pi = softmax_policy(theta)
    if deterministic_agent:
        pi = one_hot_policy(theta.argmax(-1), A)
    return mdp, pi, softmax_policy(theta_c), theta, theta_c


def close(a, b, tol=TOL):
    return torch.allclose(a, b, atol=tol, rtol=0)


@pytest.fixture(params=CASES, ids=lambda c: f"S{c[0]}A{c[1]}U{c[2]}seed{c[6]}")
def case(request):
    return request.param


# ----- Lemma 1 -------------------------------------------------------------------------


@pytest.mark.parametrize("deterministic_agent", [False, True])
def test_lemma1_expected_reward_for_any_state_distribution(case, deterministic_agent):
    mdp, pi, f, _, _ = setup(case, deterministic_agent)
    m_c = conjugate_mdp(mdp, pi)
    gen = torch.Generator().manual_seed(7)
    for _ in range(3):
        d = torch.rand(mdp.n_states, generator=gen, dtype=torch.float64)
        d = d / d.sum()
        # eq. 9: sum_s d sum_u f sum_a pi sum_s' P R
        e5 = torch.einsum("s,su,sua,sax,sax->", d, f, pi, mdp.P, mdp.R)
        # eq. 10: sum_s d sum_u f sum_s' P^C R^C
        ec = torch.einsum("s,su,sux,sux->", d, f, m_c.P, m_c.R)
        assert abs(e5 - ec) < TOL
        if mdp.reward_probs is not None:
            # the full reward distribution of r_t agrees too (eq. 7 as a distribution)
            p5 = torch.einsum("s,su,sua,sax,saxk->k", d, f, pi, mdp.P, mdp.reward_probs)
            pc = torch.einsum("s,su,sux,suxk->k", d, f, m_c.P, m_c.reward_probs)
            for value in mdp.reward_values.unique():
                assert (
                    abs(p5[mdp.reward_values == value].sum() - pc[m_c.reward_values == value].sum())
                    < TOL
                )


# ----- Lemma 2 and Theorem 1 --------------------------------------------------------------


def via_augmented(mdp, pi, f):
    """M^A for the fixed f, and the agent's policy on it (states s * U + u)."""
    S, U, A = pi.shape
    m_a = augmented_mdp(mdp, f)
    pi_a = pi.reshape(S * U, A)
    return m_a, pi_a


@pytest.mark.parametrize("deterministic_agent", [False, True])
def test_lemma2_per_step_state_distributions(case, deterministic_agent):
    mdp, pi, f, _, _ = setup(case, deterministic_agent)
    S, U, _ = pi.shape
    m_a, pi_a = via_augmented(mdp, pi, f)
    d5_via_a = state_distributions(m_a, pi_a, 60).reshape(61, S, U).sum(-1)
    d5_direct = state_distributions(mdp, combined_policy(pi, f), 60)
    dc = state_distributions(conjugate_mdp(mdp, pi), f, 60)
    assert close(d5_via_a, dc) and close(d5_direct, dc)
    assert close(dc.sum(-1), torch.ones(61, dtype=torch.float64))
    assert not close(dc[5], dc[0], 1e-3)  # the distribution actually moves


def test_discounted_state_distribution(case):
    mdp, pi, f, _, _ = setup(case)
    S, U, _ = pi.shape
    m_a, pi_a = via_augmented(mdp, pi, f)
    m_c = conjugate_mdp(mdp, pi)
    dc = discounted_state_distribution(m_c, f)
    assert close(discounted_state_distribution(m_a, pi_a).reshape(S, U).sum(-1), dc)
    assert close(discounted_state_distribution(mdp, combined_policy(pi, f)), dc)
    # it is sum_t gamma^t d_t (truncated where gamma^t < 1e-18) ...
    T = 400
    steps = state_distributions(m_c, f, T)
    discounts = mdp.gamma ** torch.arange(T + 1, dtype=torch.float64)
    assert close((discounts[:, None] * steps).sum(0), dc)
    # ... it sums to 1 / (1 - gamma), and J = d . r_pi
    assert abs(dc.sum() - 1 / (1 - mdp.gamma)) < TOL
    _, r_c = policy_dynamics(m_c, f)
    assert abs(dc @ r_c - expected_return(m_c, f)) < TOL


@pytest.mark.parametrize("deterministic_agent", [False, True])
def test_theorem1_values_agree(case, deterministic_agent):
    mdp, pi, f, _, _ = setup(case, deterministic_agent)
    S, U, _ = pi.shape
    m_a, pi_a = via_augmented(mdp, pi, f)
    m_c = conjugate_mdp(mdp, pi)
    V5 = evaluate_policy(mdp, combined_policy(pi, f))
    V_C = evaluate_policy(m_c, f)
    V_A = evaluate_policy(m_a, pi_a).reshape(S, U)
    assert close(V5, V_C)
    # Section 2 says M^A's value "is the same as that of M": precisely, its
    # f-average is; V_A(s, u) itself depends on u, and it is the CoMDP's Q(s, u).
    assert close((f * V_A).sum(-1), V_C)
    assert close(action_values(m_c, V_C), V_A)
    assert not close(V_A[:, 0], V_A[:, 1], 1e-6)
    # and the objective: J on M, M^A and M^C
    J = expected_return(mdp, combined_policy(pi, f))
    assert abs(J - expected_return(m_c, f)) < TOL
    assert abs(J - expected_return(m_a, pi_a)) < TOL


def test_theorem1_values_are_the_series_of_eq14(case):
    """V of M^C equals the series of eq. 14, sum_t gamma^t E_C[r_t | d_C^t(., d_s)]."""
    mdp, pi, f, _, _ = setup(case)
    m_c = conjugate_mdp(mdp, pi)
    P_f, r_f = policy_dynamics(m_c, f)
    d = torch.eye(mdp.n_states, dtype=torch.float64)  # row s: d_s
    V = torch.zeros(mdp.n_states, dtype=torch.float64)
    for t in range(400):
        V = V + mdp.gamma**t * (d @ r_f)
        d = d @ P_f
    assert close(V, evaluate_policy(mdp, combined_policy(pi, f)))


# ----- The 0/0 case of eq. 7 -------------------------------------------------------------


def test_impossible_transitions_get_zero_reward_and_never_matter():
    mdp, pi, f, _, _ = setup((8, 3, 3, 2, 1, 3, 5), deterministic_agent=True)
    m_c = conjugate_mdp(mdp, pi)
    impossible = m_c.P == 0
    assert impossible.sum() > 20  # the case really occurs here
    assert torch.isfinite(m_c.R).all() and (m_c.R[impossible] == 0).all()
    zero = int(torch.nonzero(m_c.reward_values == 0)[0])
    assert (m_c.reward_probs[impossible][:, zero] == 1).all()
    # plant arbitrary rewards where P^C = 0: nothing computed from M^C changes
    noise = 1e3 * torch.randn(
        m_c.R.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    planted = FiniteMDP(
        m_c.P, torch.where(impossible, noise, m_c.R), m_c.d0, m_c.gamma, m_c.terminal
    )
    assert close(evaluate_policy(planted, f), evaluate_policy(m_c, f))
    assert close(discounted_state_distribution(planted, f), discounted_state_distribution(m_c, f))
    V1, f1 = value_iteration(planted)
    V2, f2 = value_iteration(m_c)
    assert close(V1, V2) and torch.equal(f1, f2)
    # and the values still match M (Theorem 1 with the convention in place)
    assert close(evaluate_policy(m_c, f), evaluate_policy(mdp, combined_policy(pi, f)))


def test_conjugate_mdp_is_differentiable_through_impossible_transitions():
    """Gradients through eq. 7 stay finite where P^C = 0 and equal those of J_M."""
    mdp, _, f, theta, _ = setup((6, 3, 2, 2, 1, 0, 6))
    theta = theta.clone().requires_grad_(True)
    J_C = expected_return(conjugate_mdp(mdp, softmax_policy(theta)), f)
    J_M = expected_return(mdp, combined_policy(softmax_policy(theta), f))
    (g_c,) = torch.autograd.grad(J_C, theta)
    (g_m,) = torch.autograd.grad(J_M, theta)
    assert torch.isfinite(g_c).all() and close(g_c, g_m)


# ----- Theorem 2 -----------------------------------------------------------------------


SMALL_CASES = [c for c in CASES if c[2] ** c[0] <= 10_000]


@pytest.mark.parametrize("case", SMALL_CASES, ids=lambda c: f"S{c[0]}A{c[1]}U{c[2]}seed{c[6]}")
def test_theorem2_comdp_optimum_is_the_best_mapping(case):
    mdp, pi, _, _, _ = setup(case)
    m_c = conjugate_mdp(mdp, pi)
    V_star, f_star = value_iteration(m_c)
    J_comdp = V_star @ mdp.d0
    J_brute, _ = best_deterministic_coagent(mdp, pi)
    assert abs(J_comdp - J_brute) < TOL
    # the greedy policy of value iteration attains it on M
    J_f_star = expected_return(mdp, combined_policy(pi, one_hot_policy(f_star, pi.shape[1])))
    assert abs(J_f_star - J_brute) < TOL
    # policy iteration agrees, and the optimum is per state (V* >= V^f for every f)
    V_pi, _ = policy_iteration(m_c)
    assert close(V_pi, V_star)
    gen = torch.Generator().manual_seed(1)
    for _ in range(50):
        f = softmax_policy(
            3 * torch.randn(mdp.n_states, pi.shape[1], generator=gen, dtype=torch.float64)
        )
        assert (evaluate_policy(mdp, combined_policy(pi, f)) <= V_star + TOL).all()
    # the mapping matters: the worst deterministic f is clearly worse
    worst = min(
        float(
            expected_return(mdp, combined_policy(pi, one_hot_policy(torch.tensor(c), pi.shape[1])))
        )
        for c in itertools.product(range(pi.shape[1]), repeat=mdp.n_states)
    )
    assert J_brute - worst > 1e-2


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("S", "A", "U"), [(5, 3, 2), (6, 4, 2), (5, 2, 3)])
def test_best_pair_by_brute_force_equals_best_pair_via_comdps(S, A, U, seed):
    mdp = random_mdp(S, A, branching=3, n_terminal=1, seed=seed)
    brute = best_deterministic_pair(mdp, U)
    via = best_pair_via_comdp(mdp, U)
    assert abs(brute.J - via.J) < TOL
    pi = u_only_agent_policy(one_hot_policy(brute.phi, A), S)
    assert (
        abs(expected_return(mdp, combined_policy(pi, one_hot_policy(brute.f, U))) - brute.J) < TOL
    )
    J_star = policy_iteration(mdp)[0] @ mdp.d0
    assert brute.J - J_star <= TOL
    if U >= A:  # a u-only agent with enough codes can realise every policy of M
        assert abs(brute.J - J_star) < TOL


# ----- Theorem 3 -----------------------------------------------------------------------


def test_theorem3_policy_gradient_components(case):
    mdp, _, _, theta, theta_c = setup(case)
    theta = theta.clone().requires_grad_(True)
    theta_c = theta_c.clone().requires_grad_(True)
    J_M = joint_return(mdp, theta, theta_c)
    g_theta, g_theta_c = torch.autograd.grad(J_M, (theta, theta_c))

    J_A = augmented_return(mdp, theta, softmax_policy(theta_c))  # f fixed in M^A's dynamics
    (g_A,) = torch.autograd.grad(J_A, theta)
    J_C = conjugate_return(mdp, softmax_policy(theta), theta_c)  # pi fixed in M^C's dynamics
    (g_C,) = torch.autograd.grad(J_C, theta_c)

    assert abs(J_A - J_M) < TOL and abs(J_C - J_M) < TOL
    assert close(g_A, g_theta) and close(g_C, g_theta_c)
    assert g_theta.abs().max() > 1e-3 and g_theta_c.abs().max() > 1e-3


def test_theorem3_gradient_matches_finite_differences():
    mdp, _, _, theta, theta_c = setup(CASES[1])
    rho = torch.cat([theta.flatten(), theta_c.flatten()]).requires_grad_(True)
    n = theta.numel()

    def J(r):
        return joint_return(mdp, r[:n].reshape(theta.shape), r[n:].reshape(theta_c.shape))

    (grad,) = torch.autograd.grad(J(rho), rho)
    h = 1e-5
    with torch.no_grad():
        eye = torch.eye(rho.numel(), dtype=torch.float64)
        numeric = torch.stack([(J(rho + h * e) - J(rho - h * e)) / (2 * h) for e in eye])
    assert close(grad, numeric, 1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gradient_ascent_on_J_finds_the_best_pair_of_the_example(seed):
    """rho <- rho + alpha dJ_M/drho (the paper's closing remark) on the walk-through MDP.

    The agent is u-only (its logits are shared by all states); from random
    starts, exact gradient ascent ends within 1e-3 of the best deterministic pair.
    """
    from coagents.comdp.example import example_mdp

    mdp = example_mdp()
    best = best_deterministic_pair(mdp, 2).J
    gen = torch.Generator().manual_seed(seed)
    phi = torch.randn(2, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    theta_c = torch.randn(3, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    start = joint_return(mdp, phi.expand(3, 2, 2), theta_c).item()
    for _ in range(300):
        J = joint_return(mdp, phi.expand(3, 2, 2), theta_c)
        g_phi, g_c = torch.autograd.grad(J, (phi, theta_c))
        with torch.no_grad():
            phi += 10.0 * g_phi
            theta_c += 10.0 * g_c
    assert best - 1e-3 < J.item() <= best + TOL
    assert best - start > 0.1
