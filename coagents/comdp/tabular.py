"""A tabular Q-learning / Sarsa learner, used both as the agent and as the coagent.

The same class serves both roles of Algorithm 1; only the meaning of "state"
and "action" differs:

* agent ``A``: state = the agent's view of ``(s, u)`` (``u`` alone for an agent
  that sees only the coagent's output, or ``s * U + u``), action = ``a``;
  update ``Xi_A(s, u, a, r, s', u', a')``.
* coagent ``C``: state = ``s``, action = ``u``; update ``Xi_C(s, u, r, s', u')``.

Behaviour is epsilon-greedy. The table starts at small random values
(uniform in ``[0, init_scale)``, seeded), so the initial greedy policy is a
well-defined random deterministic policy; with all-zero tables greedy ties
would make an untrained learner's behaviour differ from its evaluated
(lowest-index) greedy policy. The table is a list of lists: the learning loop
is scalar Python, where lists are several times faster than numpy or torch.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

RULES = ("q-learning", "sarsa")


class TabularQ:
    """Tabular action values ``Q[n_states][n_actions]`` with an epsilon-greedy policy.

    Args:
        n_states, n_actions: table size.
        gamma: discount of the targets.
        alpha: constant step size.
        epsilon: exploration probability of :meth:`act`.
        rule: ``"q-learning"`` (target ``r + gamma max_b Q(s', b)``) or ``"sarsa"``
            (target ``r + gamma Q(s', a')``); the target is ``r`` when ``s'`` is terminal.
        rng: numpy generator for exploration and the initial table.
        init_scale: the initial table is uniform in ``[0, init_scale)``.
    """

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        gamma: float,
        rng: np.random.Generator,
        alpha: float = 0.1,
        epsilon: float = 0.1,
        rule: str = "q-learning",
        init_scale: float = 1e-6,
    ) -> None:
        for name, size in (("n_states", n_states), ("n_actions", n_actions)):
            if isinstance(size, bool) or not isinstance(size, int) or size < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {size!r}")
        # a sampled learner, not an exact solve: gamma = 1 is fine for episodic tasks
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        self.n_actions = n_actions
        self.gamma, self.alpha, self.epsilon = gamma, alpha, epsilon
        self.sarsa = rule == "sarsa"
        self.rng = rng
        self.q: list[list[float]] = (rng.random((n_states, n_actions)) * init_scale).tolist()

    def greedy_action(self, state: int) -> int:
        row = self.q[state]
        return row.index(max(row))

    def act(self, state: int) -> int:
        """Epsilon-greedy action in ``state``."""
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return self.greedy_action(state)

    def update(
        self, state: int, action: int, reward: float, next_state: int, next_action: int, done: bool
    ) -> None:
        """One TD update; ``done``: ``next_state`` is terminal (no bootstrap)."""
        target = reward
        if not done:
            nxt = self.q[next_state]
            target += self.gamma * (nxt[next_action] if self.sarsa else max(nxt))
        row = self.q[state]
        row[action] += self.alpha * (target - row[action])

    def table(self) -> Tensor:
        """The action values as a float64 tensor ``[n_states, n_actions]``."""
        return torch.tensor(self.q, dtype=torch.float64)

    def greedy_policy(self) -> Tensor:
        """Greedy action per state, long ``[n_states]`` (first index among exact ties)."""
        return torch.tensor([self.greedy_action(s) for s in range(len(self.q))], dtype=torch.long)
