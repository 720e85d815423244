"""The learner protocol every learner in the toolkit honours.

Section 6 of the paper: an agent together with its coagents is again an agent.
So a single coagent population, a whole :class:`~coagents.network.CoagentNetwork`
and the K&S and NAC baselines all offer the same calls, and the trainer
drives any of them, step by step, as Algorithm 1 does::

    action = learner.act(obs)                                     # a ~ pi(s)  (lines 5-6)
    loop:
        obs, reward, terminated, truncated, info = env.step(action)  # s', r   (lines 8-9)
        final = info["final_obs"] if truncated.any() else None
        action = learner.act(obs, final_obs=final)                # u', a' ~ pi(s')  (10-11)
        learner.learn(reward, terminated, truncated)              # theta <- Xi(...) (12-17)

``learn`` always refers to the transition that ended with the latest ``act``.
The vector env resets an ended episode within the step (Gymnasium's
``AutoresetMode.SAME_STEP``), so for a replica whose episode ended, ``obs``
is already the first observation of its next episode: it starts the next
transition and is never bootstrapped from. What happens at the end depends
on why the episode ended (Gymnasium's meaning of the two flags):

- ``terminated``: the MDP reached a terminal state, whose value is 0: no
  bootstrap; eligibility traces are cleared.
- ``truncated``: the episode was cut from outside the MDP (a time limit): the
  state reached still has a value, so every TD learner bootstraps from the
  episode's *final* observation, ``info["final_obs"]``, which ``act`` then
  receives as ``final_obs`` (Q(lambda) Watkins: ``max_a Q(s_final, a)``;
  Sarsa(lambda): ``Q(s_final, a_final)`` with ``a_final`` drawn at
  ``s_final``; the TD critic: ``V(s_final)``; NAC's LSTD-Q: ``phi(s_final)``
  as the successor; K&S has no values and scores the episode up to the cut);
  then traces are cleared and the next episode starts.
- both: counts as terminated.

``final_obs`` is given only on steps where some replica was truncated (its
rows for the other replicas are ignored): the pass at ``s_final`` costs a
second forward pass and draws, which ordinary steps do not pay. Treating a
time limit as a terminal state instead teaches the learners that the states
where time ran out are worth 0; on a task with a constant reward and a time
limit the values would never settle (``tests/test_truncation.py``).

Greedy mode: ``learner.eval()`` (``train(False)``) makes ``act`` return the
most likely action (argmax for Q units, the likelier output for actors, the
mean for Gaussian actors) without drawing noise or changing any state, so
evaluation episodes leave training exactly where it was; ``learn`` raises in
greedy mode; ``learner.train()`` goes back.

All tensors carry a leading batch dimension ``B``: independent replicas
(trials) run side by side.

``Box`` actions: ``act`` may return values outside the action space's bounds
(an unbounded Gaussian actor); the env the trainer steps gets them clipped to
the bounds, in training and in greedy evaluation (:mod:`coagents.spaces`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Learner(Protocol):
    """What the trainer needs of a learner.

    Attributes:
        batch_size: the number of replicas ``B``.
        training: ``False`` in greedy mode (``eval()``).
    """

    batch_size: int
    training: bool

    def act(self, obs: torch.Tensor, *, final_obs: torch.Tensor | None = None) -> torch.Tensor:
        """Sample the output for ``obs`` ``[B, ...]``; returns ``[B, ...]``.

        ``final_obs`` ``[B, ...]``: on steps where some replica was truncated,
        the final observations of the ended episodes (``info["final_obs"]``).
        """
        ...

    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None,
        *,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Update from the last transition.

        Args:
            reward: ``[B]`` float.
            terminated: ``[B]`` bool, the transition reached a terminal state
                (no bootstrap; traces are cleared).
            truncated: ``[B]`` bool, the episode was cut (bootstrap from the
                final observation given to the latest ``act``; traces are
                cleared); ``None``: none was.
            mask: ``[B]`` bool, replicas that learn (frozen ones keep their
                parameters); ``None`` for all.

        Returns:
            named TD errors (or other per-step learning signals) for logging.
        """
        ...

    def reset(self, mask: torch.Tensor) -> None:
        """Clear episodic state for replicas in ``mask`` ``[B]`` bool."""
        ...

    def train(self, mode: bool = True):
        """Training mode (``True``) or greedy mode (``False``); returns the learner."""
        ...

    def eval(self):
        """Greedy mode: ``train(False)``."""
        ...


def check_batch_size(batch_size: object) -> int:
    """``batch_size`` as every learner's ``setup`` takes it: an ``int >= 1`` (not a bool).

    Raises:
        ValueError: anything else, naming the value.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    return batch_size
