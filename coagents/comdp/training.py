"""Algorithm 1, APCA(k), with a tabular agent and coagent on a sampled :class:`FiniteMDP`.

The loop follows the paper's pseudocode line by line: ``s ~ d0``, ``u ~ C(s)``,
``a ~ A(view(s, u))``; then per step ``s' ~ P(s, a, .)``, ``r ~ R(s, a, s', .)``,
``u' ~ C(s')``, ``a' ~ A(view(s', u'))``; the agent updates if
``schedule.learns(0)``, the coagent if ``schedule.learns(1)``; then
``schedule.advance()``. An episode ends on entering a terminal state (no
bootstrap) or after ``max_episode_steps`` steps (a truncation: the last update
bootstraps as usual). Learning stops after ``steps`` steps of ``M`` in all.

The learned pair is read out greedily and its return evaluated exactly.
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass

import numpy as np
from torch import Tensor

from coagents.apca import APCASchedule
from coagents.comdp.evaluation import expected_return
from coagents.comdp.finite_mdp import FiniteMDP, check_mdp
from coagents.comdp.policies import combined_policy, one_hot_policy, u_only_agent_policy
from coagents.comdp.tabular import TabularQ
from coagents.comdp.validation import check_int

AGENT_VIEWS = ("u", "su")


@dataclass(frozen=True)
class APCAResult:
    """Outcome of one run.

    Attributes:
        J: exact return on ``M`` of the greedy pair.
        pi: the greedy agent policy ``[S, U, A]`` (one-hot).
        f: the greedy coagent mapping ``[S, U]`` (one-hot).
        episodes: episodes started.
        agent_updates, coagent_updates: how many steps each learner updated on.
        agent_q: the agent's final table ``[n_views, A]`` (``n_views = U`` or ``S * U``).
        coagent_q: the coagent's final table ``[S, U]``.
    """

    J: float
    pi: Tensor
    f: Tensor
    episodes: int
    agent_updates: int
    coagent_updates: int
    agent_q: Tensor
    coagent_q: Tensor


def _cumulative(p: Tensor) -> list:
    """Nested lists of cumulative sums over the last axis, ending in exactly 1.0.

    With ``x`` uniform in ``[0, 1)``, ``bisect_right(cum, x)`` is then always an
    index of positive probability (rounding cannot select a trailing zero).
    """
    cum = p.detach().cumsum(dim=-1)
    return (cum / cum[..., -1:]).tolist()


def _sample(cum: list[float], x: float) -> int:
    return min(bisect.bisect_right(cum, x), len(cum) - 1)


def greedy_pair(
    mdp: FiniteMDP, agent: TabularQ, coagent: TabularQ, n_codes: int, view: str
) -> tuple[Tensor, Tensor]:
    """The greedy ``(pi[S, U, A], f[S, U])`` of two tabular learners."""
    S, A = mdp.n_states, mdp.n_actions
    if view == "u":
        pi = u_only_agent_policy(one_hot_policy(agent.greedy_policy(), A), S)
    else:
        pi = one_hot_policy(agent.greedy_policy().reshape(S, n_codes), A)
    return pi, one_hot_policy(coagent.greedy_policy(), n_codes)


def run_apca(
    mdp: FiniteMDP,
    *,
    n_codes: int,
    k: int,
    steps: int,
    seed: int = 0,
    agent_view: str = "u",
    alpha: float = 0.1,
    epsilon: float = 0.1,
    rule: str = "q-learning",
    max_episode_steps: int = 1000,
) -> APCAResult:
    """Run APCA(k) for ``steps`` steps of ``mdp`` and evaluate the greedy pair exactly.

    Args:
        mdp: the base MDP (rewards are sampled from its distribution if it has one).
        n_codes: ``U``, the size of the coagent's output set.
        k: APCA block length (0: both learn every step; ``k > steps``: only the
            agent ever learns, i.e. the first partial optimisation of APCA(inf)).
        steps: total steps of ``M``.
        seed: seeds the environment and both learners (independent streams).
        agent_view: ``"u"`` (the agent sees only ``u``) or ``"su"`` (it sees ``(s, u)``).
        alpha, epsilon, rule: the learners' settings (shared by agent and coagent).
        max_episode_steps: truncation length of an episode.
    """
    check_mdp(mdp)
    n_codes = check_int("n_codes", n_codes, 1)
    schedule = APCASchedule(k=k)  # validates k before any work
    if agent_view not in AGENT_VIEWS:
        raise ValueError(f"agent_view must be one of {AGENT_VIEWS}, got {agent_view!r}")
    if steps < 0 or max_episode_steps < 1:
        raise ValueError(
            f"need steps >= 0 and max_episode_steps >= 1, got {steps}, {max_episode_steps}"
        )
    if mdp.d0[~mdp.terminal].sum() <= 0:
        raise ValueError("d0 puts no mass on non-terminal states: no episode can take a step")
    S, A, U = mdp.n_states, mdp.n_actions, n_codes
    env_rng, agent_rng, coagent_rng = np.random.default_rng(seed).spawn(3)
    n_views = U if agent_view == "u" else S * U
    common = {"gamma": mdp.gamma, "alpha": alpha, "epsilon": epsilon, "rule": rule}
    agent = TabularQ(n_views, A, rng=agent_rng, **common)
    coagent = TabularQ(S, U, rng=coagent_rng, **common)

    cum_d0 = _cumulative(mdp.d0)
    cum_P = _cumulative(mdp.P)
    R = mdp.R.tolist()
    cum_r = None if mdp.reward_probs is None else _cumulative(mdp.reward_probs)
    r_values = None if mdp.reward_values is None else mdp.reward_values.tolist()
    terminal = mdp.terminal.tolist()
    uniform = env_rng.random

    def view(s: int, u: int) -> int:
        return u if agent_view == "u" else s * U + u

    def reward(s: int, a: int, s2: int) -> float:
        if cum_r is None:
            return R[s][a][s2]
        return r_values[_sample(cum_r[s][a][s2], uniform())]

    count = episodes = agent_updates = coagent_updates = 0
    while count < steps:
        episodes += 1
        s = _sample(cum_d0, uniform())
        if terminal[s]:
            continue
        u = coagent.act(s)
        a = agent.act(view(s, u))
        for t in itertools.count(1):
            s2 = _sample(cum_P[s][a], uniform())
            r = reward(s, a, s2)
            done = terminal[s2]
            u2 = 0 if done else coagent.act(s2)
            a2 = 0 if done else agent.act(view(s2, u2))
            if schedule.learns(0):
                agent.update(view(s, u), a, r, view(s2, u2), a2, done)
                agent_updates += 1
            if schedule.learns(1):
                coagent.update(s, u, r, s2, u2, done)
                coagent_updates += 1
            s, u, a = s2, u2, a2
            schedule.advance()
            count += 1
            if done or t >= max_episode_steps or count >= steps:
                break

    pi, f = greedy_pair(mdp, agent, coagent, U, agent_view)
    J = float(expected_return(mdp, combined_policy(pi, f)))
    return APCAResult(
        J, pi, f, episodes, agent_updates, coagent_updates, agent.table(), coagent.table()
    )
