"""The learner protocol every learner in the toolkit honours.

Section 6 of the paper: an agent together with its coagents is again an agent.
So a single coagent population, a whole :class:`~coagents.network.CoagentNetwork`
and the K&S and NAC baselines all offer the same three calls, and the trainer
drives any of them, step by step, as Algorithm 1 does::

    action = learner.act(obs)                  # a ~ pi(s)               (lines 5-6)
    loop:
        obs, reward, done = env.step(action)   # s', r                   (lines 8-9)
        action = learner.act(obs)              # u', a' ~ pi(s')         (lines 10-11)
        learner.learn(reward, done)            # theta <- Xi(s,u,a,r,s',u',a')  (12-17)

``learn`` always refers to the transition that ended with the latest ``act``;
when ``done`` is set, ``obs`` given to that ``act`` is the first observation of
the next episode (it starts the next transition, and is not bootstrapped
from). All tensors carry a leading batch dimension ``B``: independent
replicas (trials) run side by side.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Learner(Protocol):
    """What the trainer needs of a learner.

    Attributes:
        batch_size: the number of replicas ``B``.
    """

    batch_size: int

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Sample the output for ``obs`` ``[B, ...]``; returns ``[B, ...]``."""
        ...

    def learn(
        self, reward: torch.Tensor, done: torch.Tensor, *, mask: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Update from the last transition.

        Args:
            reward: ``[B]`` float.
            done: ``[B]`` bool, the transition ended the episode (no bootstrap;
                traces are cleared).
            mask: ``[B]`` bool, replicas that learn (frozen ones keep their
                parameters); ``None`` for all.

        Returns:
            named TD errors (or other per-step learning signals) for logging.
        """
        ...

    def reset(self, mask: torch.Tensor) -> None:
        """Clear episodic state for replicas in ``mask`` ``[B]`` bool."""
        ...
