"""coagents.comdp against an independent reference, to 1e-13.

The reference below is written from the paper's equations with scalar Python
loops and NumPy only (no torch, nothing imported from the package): eq. 6
(``P^C``), eq. 7 (``R^C``, 0 where ``P^C = 0``), the Markov chain of a policy
with terminal states made zero-reward self-loops, and ``V = (I - gamma P)^-1 r``
by ``numpy.linalg.solve``. The package computes the same things with einsum,
torch.where and torch.linalg.solve, so agreement to 1e-13 is agreement to
float64 rounding.
"""

import numpy as np
import pytest
import torch

from coagents.comdp import (
    augmented_mdp,
    combined_policy,
    conjugate_mdp,
    evaluate_policy,
    expected_return,
    random_mdp,
    softmax_policy,
)

pytestmark = pytest.mark.usefixtures("single_threaded_torch")


TOL = 1e-13


def ref_conjugate(P, R, pi):
    """Eqs. 6 and 7 entry by entry: ``(P^C, R^C)``, each ``[S, U, S]``."""
    S, A, _ = P.shape
    U = pi.shape[1]
    PC, RC = np.zeros((S, U, S)), np.zeros((S, U, S))
    for s in range(S):
        for u in range(U):
            for x in range(S):
                den = sum(pi[s, u, a] * P[s, a, x] for a in range(A))
                num = sum(pi[s, u, a] * P[s, a, x] * R[s, a, x] for a in range(A))
                PC[s, u, x] = den
                RC[s, u, x] = num / den if den > 0 else 0.0
    return PC, RC


def ref_values(P, R, policy, gamma, terminal):
    """``V[S]`` of ``policy[S, A]`` on ``(P, R)`` with terminal states absorbing at reward 0."""
    S, A, _ = P.shape
    M, r = np.zeros((S, S)), np.zeros(S)
    for s in range(S):
        if terminal[s]:
            M[s, s] = 1.0
            continue
        for a in range(A):
            for x in range(S):
                M[s, x] += policy[s, a] * P[s, a, x]
                r[s] += policy[s, a] * P[s, a, x] * R[s, a, x]
    return np.linalg.solve(np.eye(S) - gamma * M, r)


def ref_combined(pi, f):
    S, U, A = pi.shape
    return np.array(
        [[sum(f[s, u] * pi[s, u, a] for u in range(U)) for a in range(A)] for s in range(S)]
    )


# (S, A, U, branching, n_terminal, n_reward_values, seed)
CASES = [
    (3, 2, 2, None, 0, 0, 0),
    (5, 3, 2, 2, 1, 0, 1),
    (6, 2, 3, 3, 1, 4, 2),
    (8, 4, 3, 2, 2, 0, 3),
]


@pytest.mark.parametrize("agent", ["softmax", "with-zeros", "float32"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"S{c[0]}A{c[1]}U{c[2]}seed{c[6]}")
def test_conjugate_mdp_and_values_match_the_reference(case, agent):
    S, A, U, branching, n_terminal, n_rewards, seed = case
    mdp = random_mdp(
        S, A, branching=branching, n_terminal=n_terminal, n_reward_values=n_rewards, seed=seed
    )
    gen = torch.Generator().manual_seed(200 + seed)
    pi = softmax_policy(2 * torch.randn(S, U, A, generator=gen, dtype=torch.float64))
    if agent == "with-zeros":
        pi = torch.nn.functional.one_hot(pi.argmax(-1), A).to(torch.float64)
    f = softmax_policy(torch.randn(S, U, generator=gen, dtype=torch.float64))
    if agent == "float32":  # the package renormalises in float64; so does the reference
        pi32 = pi.float() / pi.float().sum(-1, keepdim=True)
        pi_given, pi = pi32, pi32.double() / pi32.double().sum(-1, keepdim=True)
    else:
        pi_given = pi
    P, R, terminal = mdp.P.numpy(), mdp.R.numpy(), mdp.terminal.numpy()
    pi_np, f_np = pi.numpy(), f.numpy()

    m_c = conjugate_mdp(mdp, pi_given)
    PC, RC = ref_conjugate(P, R, pi_np)
    assert np.abs(m_c.P.numpy() - PC).max() < TOL
    assert np.abs(m_c.R.numpy() - RC).max() < TOL
    if agent == "with-zeros" and branching is not None:
        assert (PC == 0).any()  # the 0/0 case is exercised

    V_ref = ref_values(PC, RC, f_np, mdp.gamma, terminal)
    assert np.abs(evaluate_policy(m_c, f).numpy() - V_ref).max() < TOL
    V_M_ref = ref_values(P, R, ref_combined(pi_np, f_np), mdp.gamma, terminal)
    assert np.abs(evaluate_policy(mdp, combined_policy(pi_given, f)).numpy() - V_M_ref).max() < TOL
    J_ref = float(mdp.d0.numpy() @ V_ref)
    assert abs(float(expected_return(m_c, f)) - J_ref) < TOL
    assert np.abs(V_ref - V_M_ref).max() < 1e-12  # Theorem 1, in the reference itself
    assert np.abs(V_ref).max() > 0.1

    # M^A: P^A[(s,u), a, (s',u')] = P[s,a,s'] f[s',u'], V^A = the CoMDP's Q
    m_a = augmented_mdp(mdp, f)
    PA = np.array(  # [(s,u), a, (s',u')] entry by entry
        [
            [[P[s, a, x] * f_np[x, v] for x in range(S) for v in range(U)] for a in range(A)]
            for s in range(S)
            for _ in range(U)
        ]
    )
    RA = np.array(
        [
            [[R[s, a, x] for x in range(S) for _ in range(U)] for a in range(A)]
            for s in range(S)
            for _ in range(U)
        ]
    )
    assert np.abs(m_a.P.numpy() - PA).max() < TOL
    V_A_ref = ref_values(PA, RA, pi_np.reshape(S * U, A), mdp.gamma, np.repeat(terminal, U))
    assert np.abs(evaluate_policy(m_a, pi_given.reshape(S * U, A)).numpy() - V_A_ref).max() < TOL
