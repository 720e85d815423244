"""A three-state worked example of M, M^A and M^C.

Printed by ``python -m coagents.comdp --example`` (the walk-through in ``docs/comdp.md``).

States: 0 ("start"), 1 ("middle"), 2 (terminal). Actions: 0 ("walk"), 1 ("jump").

* start, walk: to middle w.p. 0.8 or stay w.p. 0.2, reward 0.
* start, jump: to the terminal state, reward 1.
* middle, walk: to the terminal state, reward -1.
* middle, jump: to the terminal state w.p. 0.5 with reward 3, else back to start (reward 0).

``gamma = 0.9``, ``d0 = (1, 0, 0)``, ``U = 2`` codes. The agent sees only the code
``u``: code 0 means "walk", code 1 means "jump w.p. 0.75, else walk". The
coagent's initial mapping sends both states to either code with probability 1/2.
The best deterministic pair walks in start and jumps in middle, so the coagent
must give the two states different codes.
"""

from __future__ import annotations

import itertools

import torch

from coagents.comdp.conjugate import augmented_mdp, conjugate_mdp
from coagents.comdp.evaluation import (
    action_values,
    evaluate_policy,
    expected_return,
    value_iteration,
)
from coagents.comdp.finite_mdp import FiniteMDP
from coagents.comdp.policies import combined_policy, one_hot_policy, u_only_agent_policy
from coagents.comdp.search import best_deterministic_pair, best_pair_via_comdp

STATE_NAMES = ("start", "middle", "end")


def example_mdp() -> FiniteMDP:
    """The base MDP of the module docstring."""
    P = torch.zeros(3, 2, 3, dtype=torch.float64)
    R = torch.zeros(3, 2, 3, dtype=torch.float64)
    P[0, 0, 1], P[0, 0, 0] = 0.8, 0.2
    P[0, 1, 2], R[0, 1, 2] = 1.0, 1.0
    P[1, 0, 2], R[1, 0, 2] = 1.0, -1.0
    P[1, 1, 2], R[1, 1, 2] = 0.5, 3.0
    P[1, 1, 0] = 0.5
    P[2, :, 2] = 1.0
    terminal = torch.tensor([False, False, True])
    return FiniteMDP(P, R, torch.tensor([1.0, 0.0, 0.0]), 0.9, terminal)


def example_agent() -> torch.Tensor:
    """The agent's u-only policy ``pi[S=3, U=2, A=2]``."""
    phi = torch.tensor([[1.0, 0.0], [0.25, 0.75]], dtype=torch.float64)
    return u_only_agent_policy(phi, 3)


def example_coagent() -> torch.Tensor:
    """The coagent's initial mapping ``f[S=3, U=2]`` (uniform)."""
    return torch.full((3, 2), 0.5, dtype=torch.float64)


def _row(values: torch.Tensor, width: int = 8) -> str:
    return " ".join(f"{float(v):{width}.4f}" for v in values)


def print_example() -> None:
    """Print the walk-through shown in ``docs/comdp.md``."""
    mdp, pi, f = example_mdp(), example_agent(), example_coagent()
    print("Base MDP M (S=3: start, middle, end[terminal]; A=2: walk, jump; gamma=0.9, d0=start)")
    for s in range(2):
        for a, name in enumerate(("walk", "jump")):
            print(
                f"  P[{STATE_NAMES[s]}, {name}, :] = {_row(mdp.P[s, a])}   R = {_row(mdp.R[s, a])}"
            )
    print("Agent pi(s, u, a), the same in every state (it sees only u):")
    for u in range(2):
        print(f"  u={u}: P(walk), P(jump) = {_row(pi[0, u])}")
    print("Coagent f(s, u): uniform, f[s, :] = (0.5, 0.5)")

    m_c = conjugate_mdp(mdp, pi)
    print("\nConjugate MDP M^C (states S, actions U), eqs. 6 and 7:")
    for s in range(2):
        for u in range(2):
            impossible = [STATE_NAMES[x] for x in range(3) if m_c.P[s, u, x] == 0]
            note = f"   (0/0 -> R^C := 0 at s'={', '.join(impossible)})" if impossible else ""
            print(
                f"  P^C[{STATE_NAMES[s]}, u={u}, :] = {_row(m_c.P[s, u])}   "
                f"R^C = {_row(m_c.R[s, u])}{note}"
            )

    V_M = evaluate_policy(mdp, combined_policy(pi, f))
    V_C = evaluate_policy(m_c, f)
    m_a = augmented_mdp(mdp, f)
    V_A = evaluate_policy(m_a, pi.reshape(6, 2)).reshape(3, 2)
    Q_C = action_values(m_c, V_C)
    print("\nValues (Theorem 1: V of M with the pair = V of M^C under f):")
    print(f"  V_M    = {_row(V_M)}")
    print(f"  V_M^C  = {_row(V_C)}")
    print(f"  V_M^A(s, u)  u=0: {_row(V_A[:, 0])}   u=1: {_row(V_A[:, 1])}")
    print(f"  Q_M^C(s, u)  u=0: {_row(Q_C[:, 0])}   u=1: {_row(Q_C[:, 1])}   (= V_M^A)")
    print(f"  sum_u f V_M^A = {_row((f * V_A).sum(-1))}   (= V_M)")
    J = float(expected_return(mdp, combined_policy(pi, f)))
    print(f"  J = d0 . V_M = {J:.4f}")

    V_star, f_star = value_iteration(m_c)
    J_f = float(expected_return(mdp, combined_policy(pi, one_hot_policy(f_star, 2))))
    print("\nOptimal coagent for this agent (value iteration on M^C, Theorem 2):")
    print(
        f"  f*(start), f*(middle) = u{int(f_star[0])}, u{int(f_star[1])};  "
        f"J = {float(V_star @ mdp.d0):.4f} (evaluated on M: {J_f:.4f})"
    )

    names = ("walk", "jump")
    f_fixed = one_hot_policy(f_star, 2)
    tables = [torch.tensor(t) for t in itertools.product(range(2), repeat=2)]
    scores = [
        float(
            expected_return(
                mdp, combined_policy(u_only_agent_policy(one_hot_policy(t, 2), 3), f_fixed)
            )
        )
        for t in tables
    ]
    top = max(range(len(tables)), key=scores.__getitem__)
    print("Then the agent's partial optimisation (Expression 4) with f* fixed, over its 4 tables:")
    print(
        f"  phi = (u0 -> {names[int(tables[top][0])]}, u1 -> {names[int(tables[top][1])]});  "
        f"J = {scores[top]:.4f}"
    )

    best = best_deterministic_pair(mdp, 2)
    via = best_pair_via_comdp(mdp, 2)
    print("Best deterministic pair (brute force over 4 agent tables x 4 mappings):")
    print(
        f"  phi = (u0 -> {names[int(best.phi[0])]}, u1 -> {names[int(best.phi[1])]}), "
        f"f(start) = u{int(best.f[0])}, f(middle) = u{int(best.f[1])};  J = {best.J:.4f}"
    )
    print(f"  via the CoMDP of each agent table: J = {via.J:.4f}")
