"""The augmented MDP ``M^A`` (Section 2) and the Conjugate MDP ``M^C`` (Section 4, eqs. 6-7).

Given a base MDP ``M`` (``P[S, A, S]``, ``R[S, A, S]``), an agent policy
``pi[S, U, A]`` and a coagent mapping ``f[S, U]``:

* ``M^A`` is the MDP the *agent* faces when ``f`` is fixed: states ``S x U``
  (flattened as ``s * U + u``), actions ``A``. The ``S`` part moves by ``P``, then
  ``u' ~ f(s', .)``; rewards ignore ``u``; the first ``u`` is drawn from
  ``f(s_0, .)`` (Algorithm 1, line 5), so ``d0^A(s, u) = d0(s) f(s, u)``.
* ``M^C`` is the MDP the *coagent* faces when ``pi`` is fixed: states ``S``,
  actions ``U``, ``P^C(s, u, s') = sum_a pi(s, u, a) P(s, a, s')`` (eq. 6) and
  expected reward ``R^C(s, u, s') = sum_a pi P R / sum_a pi P`` (eq. 7).

The 0/0 case of eq. 7. When ``sum_a pi(s, u, a) P(s, a, s') = 0`` the transition
``(s, u, s')`` is impossible and eq. 7 is undefined. We set ``R^C := 0`` there
(and, for a reward distribution, a point mass at reward 0). This choice cannot
change any result: every expectation over ``M^C`` weights ``R^C(s, u, s')`` by
``P^C(s, u, s')``, which is exactly that zero denominator, so any finite value
gives the same values, state distributions, ``J`` and optimal policies
(``tests/test_comdp_theorems.py`` checks this by planting other values).

Derivatives in ``pi``. ``R^C`` is discontinuous at a 0/0 (its limit as ``pi``
moves off the boundary of the simplex is the reward of whichever action gets
the mass), so ``R^C`` itself has no derivative there, and one taken through the
product ``P^C * R^C`` would miss ``sum_a dpi P R``. So ``M^C`` carries the
un-normalised expected reward ``PR^C(s, u, s') = sum_a pi P R`` (eq. 7's
numerator, linear in ``pi``) as :attr:`FiniteMDP.PR` (so
:attr:`FiniteMDP.weighted_R` is it), and every exact computation reads that.
Hence ``V``, ``Q``, ``J`` and the state distributions of ``M^C`` are
differentiable in ``pi`` everywhere on the simplex, including
where ``pi`` has zeros (one-sided, along directions into the simplex), and
their derivatives are those of the same quantities on ``M`` under the combined
policy (tested against finite differences). ``R^C`` and the reward
distribution of ``M^C`` are for reading and sampling; do not differentiate them
at a 0/0.
"""

from __future__ import annotations

import torch
from torch import Tensor

from coagents.comdp.finite_mdp import DTYPE, FiniteMDP, check_mdp
from coagents.comdp.policies import check_agent_policy, check_coagent_policy


def augmented_state(s: int, u: int, n_codes: int) -> int:
    """Index of the ``M^A`` state ``(s, u)``: ``s * U + u``."""
    return s * n_codes + u


def augmented_mdp(mdp: FiniteMDP, f: Tensor) -> FiniteMDP:
    """``M^A`` for a fixed coagent mapping ``f[S, U]``: an MDP on ``S * U`` states.

    Shapes: ``P^A[(s, u), a, (s', u')] = P[s, a, s'] f[s', u']`` and
    ``R^A[(s, u), a, (s', u')] = R[s, a, s']``, both ``[S*U, A, S*U]``;
    ``d0^A[(s, u)] = d0[s] f[s, u]``; ``(s, u)`` is terminal iff ``s`` is.
    The agent's policy on ``M^A`` is ``pi.reshape(S * U, A)``.
    """
    check_mdp(mdp)
    S, A = mdp.n_states, mdp.n_actions
    f = check_coagent_policy(f, S, tol=mdp.tol)
    U = f.shape[1]
    N = S * U

    def lift(x: Tensor) -> Tensor:
        """``x[s, a, s', ...] -> x[(s, u), a, (s', u'), ...]`` (constant in u and u')."""
        rest = x.shape[3:]
        x = x[:, None, :, :, None].expand(S, U, A, S, U, *rest)
        return x.reshape(N, A, N, *rest)

    f_next = f.reshape(1, 1, N)
    P_A = lift(mdp.P) * f_next
    PR_A = lift(mdp.weighted_R) * f_next  # = P^A * R^A; carries mdp.PR's derivative, if given
    d0_A = (mdp.d0[:, None] * f).reshape(N)
    terminal_A = mdp.terminal[:, None].expand(S, U).reshape(N)
    probs_A = None if mdp.reward_probs is None else lift(mdp.reward_probs)
    return FiniteMDP(
        P_A, lift(mdp.R), d0_A, mdp.gamma, terminal_A, mdp.reward_values, probs_A, mdp.tol, PR_A
    )


def conjugate_mdp(mdp: FiniteMDP, pi: Tensor) -> FiniteMDP:
    """``M^C`` for a fixed agent policy ``pi[S, U, A]``: states ``S``, actions ``U``.

    Returns ``P^C[S, U, S]`` (eq. 6), ``R^C[S, U, S]`` (the mean of eq. 7, 0 where
    ``P^C = 0``), ``PR^C = sum_a pi P R`` (eq. 7's numerator, what exact
    computations read), the same ``d0``, ``gamma``, ``tol`` and terminal states,
    and, if ``mdp`` has a reward distribution, the distribution of eq. 7.

    ``pi`` is checked against ``mdp.tol`` (rows normalised in float32 pass) and
    renormalised. Values, ``J`` and state distributions of the result are
    differentiable in ``pi``, also where ``pi`` has zeros (one-sided there; see
    the module docstring); ``R^C`` itself is not differentiable where ``P^C = 0``.
    """
    check_mdp(mdp)
    S, A = mdp.n_states, mdp.n_actions
    pi = check_agent_policy(pi, S, None, A, tol=mdp.tol)
    P_C = torch.einsum("sua,sax->sux", pi, mdp.P)
    PR_C = torch.einsum("sua,sax->sux", pi, mdp.weighted_R)
    possible = P_C > 0
    safe = torch.where(possible, P_C, torch.ones_like(P_C))
    R_C = torch.where(possible, PR_C / safe, torch.zeros_like(P_C))

    values, probs_C = mdp.reward_values, None
    if mdp.reward_probs is not None:
        probs = mdp.reward_probs
        if not (values == 0).any():
            values = torch.cat([values, torch.zeros(1, dtype=DTYPE)])
            probs = torch.cat([probs, torch.zeros(*probs.shape[:3], 1, dtype=DTYPE)], dim=-1)
        zero = int(torch.nonzero(values == 0)[0])
        point_mass_at_zero = torch.zeros_like(values)
        point_mass_at_zero[zero] = 1.0
        point_mass_at_zero = point_mass_at_zero.expand(*P_C.shape, -1)
        weighted = torch.einsum("sua,sax,saxk->suxk", pi, mdp.P, probs)
        probs_C = torch.where(possible[..., None], weighted / safe[..., None], point_mass_at_zero)
    return FiniteMDP(P_C, R_C, mdp.d0, mdp.gamma, mdp.terminal, values, probs_C, mdp.tol, PR_C)
