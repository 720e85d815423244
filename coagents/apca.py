"""APCA(k): the approximate coordinate ascent schedule of the paper's Algorithm 1.

Algorithm 1 alternates which of two learners (the agent ``A`` and the coagent
``C``) may update its parameters, by a step counter that runs on across
episodes:

    if k == 0 or floor(count / k) % 2 == 0:  update A
    if k == 0 or floor(count / k) % 2 == 1:  update C
    count += 1

``k = 0`` means every learner updates on every step; ``k = 1`` makes them take
turns; large ``k`` approaches grouped coordinate ascent (APCA(inf)).

Generalisation to more than two groups (our choice, the paper only has two):
round-robin over ``m`` groups in blocks of ``k`` steps, i.e. group
``floor(count / k) % m`` learns. With ``m = 2`` this is exactly Algorithm 1.

The schedule is pure bookkeeping with no tensors, so the same object drives the
tabular CoMDP experiments, a :class:`~coagents.network.CoagentNetwork` and any
other learner.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class APCASchedule:
    """Which learner group may learn at each step.

    Args:
        k: block length in steps; ``0`` means all groups learn every step.
        n_groups: number of groups taking turns (Algorithm 1 has 2: agent
            first, then coagents).
        count: the running step count (line 2 of Algorithm 1); stored so that
            a resumed run continues the schedule where it stopped.
    """

    k: int = 0
    n_groups: int = 2
    count: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.k, int) or isinstance(self.k, bool) or self.k < 0:
            raise ValueError(f"APCA k must be an integer >= 0, got {self.k!r}")
        if not isinstance(self.n_groups, int) or self.n_groups < 1:
            raise ValueError(f"APCA n_groups must be an integer >= 1, got {self.n_groups!r}")
        if self.count < 0:
            raise ValueError(f"APCA count must be >= 0, got {self.count!r}")

    def active_group(self, count: int | None = None) -> int | None:
        """The index of the group that learns at ``count`` (``None``: all groups)."""
        count = self.count if count is None else count
        if self.k == 0:
            return None
        return (count // self.k) % self.n_groups

    def learns(self, group: int, count: int | None = None) -> bool:
        """Whether ``group`` updates its parameters at step ``count`` (default: now)."""
        if not 0 <= group < self.n_groups:
            raise ValueError(f"group must be in [0, {self.n_groups}), got {group}")
        active = self.active_group(count)
        return active is None or active == group

    def mask(self, count: int | None = None) -> list[bool]:
        """``[learns(g) for g in groups]`` at ``count`` (default: now)."""
        return [self.learns(g, count) for g in range(self.n_groups)]

    def advance(self, steps: int = 1) -> None:
        """Line 19 of Algorithm 1: ``count <- count + 1`` (after the updates)."""
        self.count += steps

    def state_dict(self) -> dict[str, int]:
        return {"k": self.k, "n_groups": self.n_groups, "count": self.count}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if state["k"] != self.k or state["n_groups"] != self.n_groups:
            raise ValueError(
                f"APCA schedule mismatch: checkpoint has k={state['k']}, "
                f"n_groups={state['n_groups']}; this run has k={self.k}, n_groups={self.n_groups}"
            )
        self.count = int(state["count"])
