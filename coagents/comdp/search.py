"""Brute-force search over deterministic policies (ground truth for Theorem 2 and the demo).

The pair searched in :func:`best_deterministic_pair` is the representation-
discovery setting of the demo: the agent sees only the coagent's output ``u``
(a table ``phi[U] -> A``, i.e. ``pi(s, u, .) = phi(u, .)``) and the coagent maps
each state to a code, ``f: S -> U``. A deterministic pair then acts as
``a = phi[f[s]]``. The coagent's code at a terminal state never matters, so it
is fixed to 0 and not enumerated: there are ``A^U * U^(S - #terminal)`` pairs.

Deterministic pairs are what tabular greedy learners output, so the best of
them is "the best achievable" for the demo. Over *stochastic* pairs ``J`` can be
higher only when ``U < A``: with ``U >= A`` a stochastic ``f`` composed with an
onto ``phi`` realises every policy of ``M``, so the best deterministic pair
already attains ``max_pi J_M``, the optimum of the base MDP (an upper bound for
every pair; tested).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import Tensor

from coagents.comdp.conjugate import conjugate_mdp
from coagents.comdp.evaluation import expected_return, policy_iteration
from coagents.comdp.finite_mdp import FiniteMDP, check_mdp
from coagents.comdp.policies import check_agent_policy, one_hot_policy, u_only_agent_policy
from coagents.comdp.validation import check_int

MAX_CANDIDATES = 5_000_000


def all_mappings(mdp: FiniteMDP, n_codes: int) -> Tensor:
    """Every deterministic ``f: S -> U`` with code 0 at terminal states, long ``[N, S]``."""
    check_mdp(mdp)
    n_codes = check_int("n_codes", n_codes, 1)
    live = torch.nonzero(~mdp.terminal).flatten()
    n = n_codes ** len(live)
    if n > MAX_CANDIDATES:
        raise ValueError(
            f"{n} deterministic mappings exceed the brute-force limit {MAX_CANDIDATES}"
        )
    codes = torch.tensor(
        list(itertools.product(range(n_codes), repeat=len(live))), dtype=torch.long
    )
    out = torch.zeros(n, mdp.n_states, dtype=torch.long)
    out[:, live] = codes.reshape(n, len(live))
    return out


def best_deterministic_coagent(
    mdp: FiniteMDP, pi: Tensor, chunk: int = 65_536
) -> tuple[float, Tensor]:
    """For a fixed agent ``pi[S, U, A]``: ``max_f J`` over deterministic ``f``, and that ``f``.

    Returns ``(J, f)`` with ``f`` long ``[S]`` (the code per state).
    """
    check_mdp(mdp)
    pi = check_agent_policy(pi, mdp.n_states, None, mdp.n_actions, tol=mdp.tol)
    chunk = check_int("chunk", chunk, 1)
    U = pi.shape[1]
    best_j, best_f = -float("inf"), None
    mappings = all_mappings(mdp, U)
    for start in range(0, len(mappings), chunk):
        f = mappings[start : start + chunk]
        policy = torch.einsum("nsu,sua->nsa", one_hot_policy(f, U), pi)
        j = expected_return(mdp, policy)
        i = int(j.argmax())
        if j[i] > best_j:
            best_j, best_f = float(j[i]), f[i]
    return best_j, best_f


@dataclass(frozen=True)
class BestPair:
    """The best deterministic u-only pair.

    Attributes: ``J``; ``phi`` (long ``[U]``, the action per code); ``f`` (long ``[S]``).
    """

    J: float
    phi: Tensor
    f: Tensor


def _agent_tables(n_codes: int, n_actions: int) -> Tensor:
    n_codes = check_int("n_codes", n_codes, 1)
    n = n_actions**n_codes
    if n > MAX_CANDIDATES:
        raise ValueError(f"{n} agent tables exceed the brute-force limit {MAX_CANDIDATES}")
    return torch.tensor(list(itertools.product(range(n_actions), repeat=n_codes)), dtype=torch.long)


def best_deterministic_pair(mdp: FiniteMDP, n_codes: int, chunk: int = 65_536) -> BestPair:
    """Exhaustive ``max J_M`` over every deterministic (u-only ``phi``, ``f``) pair."""
    check_mdp(mdp)
    chunk = check_int("chunk", chunk, 1)
    A = mdp.n_actions
    mappings = all_mappings(mdp, n_codes)
    best = BestPair(-float("inf"), torch.zeros(n_codes, dtype=torch.long), mappings[0])
    for phi in _agent_tables(n_codes, A):
        for start in range(0, len(mappings), chunk):
            f = mappings[start : start + chunk]
            j = expected_return(mdp, one_hot_policy(phi[f], A))
            i = int(j.argmax())
            if j[i] > best.J:
                best = BestPair(float(j[i]), phi.clone(), f[i].clone())
    return best


def best_pair_via_comdp(mdp: FiniteMDP, n_codes: int) -> BestPair:
    """The same maximum, by solving the CoMDP of each deterministic ``phi`` (Theorem 2).

    For each of the ``A^U`` agent tables, policy iteration on ``M^C`` gives the
    optimal coagent; the best over tables is the best pair. Exponentially
    cheaper than :func:`best_deterministic_pair`, and correct only if Theorem 2 is.
    """
    check_mdp(mdp)
    best = None
    for phi in _agent_tables(n_codes, mdp.n_actions):
        pi = u_only_agent_policy(one_hot_policy(phi, mdp.n_actions), mdp.n_states)
        m_c = conjugate_mdp(mdp, pi)
        V, f = policy_iteration(m_c)
        f = torch.where(mdp.terminal, torch.zeros_like(f), f)
        j = float(V @ mdp.d0)
        if best is None or j > best.J:
            best = BestPair(j, phi.clone(), f)
    return best


def uniform_return(mdp: FiniteMDP) -> float:
    """``J`` of the uniformly random policy (both ``phi`` and ``f`` uniform): a reference point."""
    check_mdp(mdp)
    uniform = torch.full((mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions, dtype=torch.float64)
    return float(expected_return(mdp, uniform))
