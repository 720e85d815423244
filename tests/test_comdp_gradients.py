"""Derivatives in pi of what M^C computes, where pi has zeros (issue 16.6), in float64.

Where ``P^C(s, u, s') = 0`` the CoMDP's reward ``R^C`` is a 0/0 (set to 0). When
``pi(s, u, a) = 0`` for an action that *could* reach ``s'``, moving mass onto
``a`` makes the transition possible, and the return changes at first order by
``P(s, a, s') R(s, a, s')``; a derivative taken through ``P^C * R^C`` misses that
(``R^C`` has no derivative there: its limit depends on which action gets the
mass). ``conjugate_mdp`` therefore carries ``PR^C = sum_a pi P R`` (linear in pi).

The checks: a hand-computed one-sided derivative; autograd against one-sided
finite differences along directions into the simplex (and central ones between
positive entries); autograd in pi equal to that of the same quantity on M under
the combined policy (Theorem 1 holds as an identity of functions, so their
derivatives must agree); and the same for f through M^A.
"""

import pytest
import torch

from coagents.comdp import (
    FiniteMDP,
    action_values,
    augmented_mdp,
    combined_policy,
    conjugate_mdp,
    evaluate_policy,
    expected_return,
    random_mdp,
    softmax_policy,
)

pytestmark = pytest.mark.usefixtures("single_threaded_torch")


H = 1e-4
"""Step of the finite differences. The 4-point one-sided rule below has error O(h^3):
about 6e-11 at h = 1e-4 on these MDPs (measured over h = 1e-3 .. 1e-6), hence FD_TOL."""
FD_TOL = 1e-9
EXACT_TOL = 1e-12

# (S, A, U, branching, n_terminal, n_reward_values, seed)
CASES = [
    (3, 2, 2, None, 0, 0, 0),
    (5, 3, 2, 2, 1, 0, 1),
    (6, 2, 3, 3, 1, 4, 2),
    (8, 4, 3, 2, 2, 0, 3),
]


def one_sided(J, x, d, h=H):
    """``d/dt J(x + t d)`` at ``t = 0+``, 4-point forward rule (exact for cubics)."""
    j = [J(x + k * h * d) for k in range(4)]
    return float((-11 * j[0] + 18 * j[1] - 9 * j[2] + 2 * j[3]) / (6 * h))


def central(J, x, d, h=H):
    """``d/dt J(x + t d)`` at ``t = 0``, 4-point central rule."""
    return float(
        (J(x - 2 * h * d) - 8 * J(x - h * d) + 8 * J(x + h * d) - J(x + 2 * h * d)) / (12 * h)
    )


def setup(case, deterministic):
    """A random MDP, an agent pi with zeros (one-hot if ``deterministic``) and a stochastic f."""
    S, A, U, branching, n_terminal, n_rewards, seed = case
    mdp = random_mdp(
        S, A, branching=branching, n_terminal=n_terminal, n_reward_values=n_rewards, seed=seed
    )
    gen = torch.Generator().manual_seed(100 + seed)
    logits = 2 * torch.randn(S, U, A, generator=gen, dtype=torch.float64)
    if deterministic:
        pi = torch.nn.functional.one_hot(logits.argmax(-1), A).to(torch.float64)
    else:  # one zero per (s, u), at a random action
        zero = torch.randint(A, (S, U), generator=gen)
        pi = softmax_policy(logits) * (1 - torch.nn.functional.one_hot(zero, A).double())
        pi = pi / pi.sum(-1, keepdim=True)
    f = softmax_policy(torch.randn(S, U, generator=gen, dtype=torch.float64))
    return mdp, pi, f


def through_R_C(mdp, pi):
    """M^C as built before the fix: from ``P^C`` and ``R^C`` alone (``PR`` = their product)."""
    P_C = torch.einsum("sua,sax->sux", pi, mdp.P)
    possible = P_C > 0
    safe = torch.where(possible, P_C, torch.ones_like(P_C))
    R_C = torch.where(possible, torch.einsum("sua,sax->sux", pi, mdp.P * mdp.R) / safe, 0 * P_C)
    return FiniteMDP(P_C, R_C, mdp.d0, mdp.gamma, mdp.terminal)


def grad(fn, x):
    x = x.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(fn(x), x)
    return g


def test_hand_computed_one_sided_derivative_at_a_deterministic_agent():
    """S = {0, 1 (terminal)}, A = {stay, leave}, U = 1. "stay" loops on 0 with reward 0,
    "leave" goes to 1 with reward 1. With pi(0, 0, :) = (1 - p, p):
    V(0) = p + gamma (1 - p) V(0), so V(0) = p / (1 - gamma + gamma p) and
    dV(0)/dp = (1 - gamma) / (1 - gamma + gamma p)^2 = 1 / (1 - gamma) = 10 at p = 0,
    where P^C(0, 0, 1) = 0 and R^C(0, 0, 1) is the 0/0. Through P^C * R^C it would be 0."""
    P = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]], dtype=torch.float64)
    R = torch.zeros(2, 2, 2, dtype=torch.float64)
    R[0, 1, 1] = 1.0
    mdp = FiniteMDP(P, R, [1.0, 0.0], 0.9, torch.tensor([False, True]))
    f = torch.ones(2, 1, dtype=torch.float64)
    pi = torch.tensor([[[1.0, 0.0]], [[1.0, 0.0]]], dtype=torch.float64)

    def J(p):
        return expected_return(conjugate_mdp(mdp, p), f)

    m_c = conjugate_mdp(mdp, pi)
    assert m_c.P[0, 0, 1] == 0 and m_c.R[0, 0, 1] == 0  # the 0/0 case is here
    d = torch.zeros_like(pi)
    d[0, 0] = torch.tensor([-1.0, 1.0])  # p up, into the simplex
    g = grad(J, pi)
    assert float((g * d).sum()) == pytest.approx(10.0, abs=EXACT_TOL)
    # (V is steep near p = 0: its 4th derivative is ~2e5, so a smaller step; J ~ 10 p
    # is tiny there, so rounding stays ~1e-15 / h)
    assert one_sided(J, pi, d, h=1e-6) == pytest.approx(10.0, abs=FD_TOL)
    # and the value away from the boundary, from the closed form: p = 0.5 -> 0.5 / 0.55
    half = pi.clone()
    half[0, 0] = torch.tensor([0.5, 0.5])
    assert float(J(half)) == pytest.approx(0.5 / 0.55, abs=EXACT_TOL)
    # M^C built from P^C and R^C alone has the same value but gets 0 here
    assert float(expected_return(through_R_C(mdp, half), f)) == pytest.approx(0.5 / 0.55)
    g_old = grad(lambda p: expected_return(through_R_C(mdp, p), f), pi)
    assert float((g_old * d).sum()) == 0.0


def simplex_directions(pi):
    """Directions inside the simplex at pi: ``(d, one_sided?)`` pairs.

    For each (s, u): from the largest entry ``b`` to each zero entry ``a`` (one-sided:
    pi cannot go below 0 at ``a``), and between ``b`` and each other positive entry
    (two-sided).
    """
    out = []
    S, U, A = pi.shape
    for s in range(S):
        for u in range(U):
            b = int(pi[s, u].argmax())
            for a in range(A):
                if a == b:
                    continue
                d = torch.zeros_like(pi)
                d[s, u, a], d[s, u, b] = 1.0, -1.0
                out.append((d, bool(pi[s, u, a] == 0)))
    return out


@pytest.mark.parametrize("deterministic", [False, True], ids=["zeros", "one-hot"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"S{c[0]}A{c[1]}U{c[2]}seed{c[6]}")
def test_gradient_in_pi_matches_finite_differences_where_pi_has_zeros(case, deterministic):
    mdp, pi, f = setup(case, deterministic)

    def J(p):
        return expected_return(conjugate_mdp(mdp, p), f)

    g = grad(J, pi)
    errors, bites = [], 0
    g_old = grad(lambda p: expected_return(through_R_C(mdp, p), f), pi)
    for d, is_one_sided in simplex_directions(pi):
        numeric = one_sided(J, pi, d) if is_one_sided else central(J, pi, d)
        errors.append(abs(float((g * d).sum()) - numeric))
        if is_one_sided and abs(float((g_old * d).sum()) - numeric) > 1e-3:
            bites += 1  # a direction where the derivative through R^C alone is wrong
    assert max(errors) < FD_TOL
    if case[3] is None:  # dense P: P^C > 0 everywhere, no 0/0, the old route was right
        assert bites == 0
    else:  # the 0/0 case matters in this MDP, so the test can fail
        assert bites >= 2


@pytest.mark.parametrize("deterministic", [False, True], ids=["zeros", "one-hot"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"S{c[0]}A{c[1]}U{c[2]}seed{c[6]}")
def test_gradient_in_pi_equals_that_of_the_combined_policy_on_M(case, deterministic):
    """V, J and Q of M^C(pi) are the same functions of pi as V, J of M under the
    combined policy and V of M^A (Theorem 1), so autograd must give the same gradients."""
    mdp, pi, f = setup(case, deterministic)
    S, U, A = pi.shape
    w = torch.rand(S, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    w_q = torch.rand(S, U, generator=torch.Generator().manual_seed(6), dtype=torch.float64)

    def V_C(p):
        return evaluate_policy(conjugate_mdp(mdp, p), f) @ w

    def V_M(p):
        return evaluate_policy(mdp, combined_policy(p, f)) @ w

    def Q_C(p):
        m_c = conjugate_mdp(mdp, p)
        return (action_values(m_c, evaluate_policy(m_c, f)) * w_q).sum()

    def V_A(p):  # V of M^A(s, u) = Q of M^C(s, u)
        return (
            evaluate_policy(augmented_mdp(mdp, f), p.reshape(S * U, A)).reshape(S, U) * w_q
        ).sum()

    g_c, g_m = grad(V_C, pi), grad(V_M, pi)
    assert g_c.abs().max() > 1e-2
    assert torch.allclose(g_c, g_m, atol=EXACT_TOL, rtol=0)
    assert torch.allclose(grad(Q_C, pi), grad(V_A, pi), atol=EXACT_TOL, rtol=0)


@pytest.mark.parametrize("case", CASES[1:], ids=lambda c: f"S{c[0]}A{c[1]}U{c[2]}seed{c[6]}")
def test_gradient_in_f_through_M_A_where_f_has_zeros(case):
    """The agent's side: J of M^A as a function of a deterministic f (held in M^A's
    dynamics and initial distribution), against J of M under the combined policy and
    one-sided finite differences."""
    mdp, pi, _ = setup(case, deterministic=False)
    S, U, A = pi.shape
    f = torch.nn.functional.one_hot(torch.arange(S) % U, U).to(torch.float64)

    def J_A(g):
        return expected_return(augmented_mdp(mdp, g), pi.reshape(S * U, A))

    def J_M(g):
        return expected_return(mdp, combined_policy(pi, g))

    g_a = grad(J_A, f)
    assert torch.allclose(g_a, grad(J_M, f), atol=EXACT_TOL, rtol=0)
    errors = []
    for s in range(S):
        for u in range(U):
            if f[s, u] == 0:
                d = torch.zeros_like(f)
                d[s, u], d[s, int(f[s].argmax())] = 1.0, -1.0
                errors.append(abs(float((g_a * d).sum()) - one_sided(J_A, f, d)))
    assert max(errors) < FD_TOL
