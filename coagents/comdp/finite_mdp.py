"""The finite MDP type ``M = (S, A, P, R)`` of Section 2, with validation and a generator.

Conventions (all tensors are ``torch.float64``):

* ``P[s, a, s']`` is ``Pr(s_{t+1} = s' | s_t = s, a_t = a)``, shape ``[S, A, S]``.
* ``R[s, a, s']`` is the *expected* reward of the transition, shape ``[S, A, S]``.
  The paper's ``R(s, a, s', r)`` is a reward *distribution*; it may be given as
  ``reward_values[K]`` with ``reward_probs[S, A, S, K]``, and ``R`` must then be its
  mean. Every exact computation in this package (values, state distributions,
  ``J``, the CoMDP's expected reward) depends on the distribution only through
  its mean, because the return is linear in the rewards; the distribution is
  only used when rewards are *sampled* (Algorithm 1, line 9).
* ``d0[s]`` is the initial state distribution, ``gamma`` in ``[0, 1)``.
* ``terminal[s]`` (bool, shape ``[S]``) marks terminal states. A terminal state is
  absorbing with zero reward: whatever rows ``P[s]`` and ``R[s]`` hold for a
  terminal ``s`` (they must still be valid, e.g. a self-loop), evaluation
  replaces them by a self-loop with reward 0 (:meth:`FiniteMDP.absorbing_dynamics`).
  So ``V(s) = 0`` at terminal states, and the discounted state distribution puts
  the geometric tail ``sum_{t >= T} gamma^t`` of an episode that ended at time
  ``T`` on the terminal state it ended in. Sampled episodes stop on entering one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

DTYPE = torch.float64
PROB_TOL = 1e-9
"""Default tolerance for "sums to 1" checks."""


def _index(mask: Tensor) -> tuple[int, ...]:
    """The first index (as a tuple) where ``mask`` is true."""
    return tuple(int(i) for i in torch.nonzero(mask)[0])


def _fmt(index: tuple[int, ...], trailing_colon: bool = False) -> str:
    inner = ", ".join(str(i) for i in index)
    if trailing_colon:
        inner = f"{inner}, :" if inner else ":"
    return f"[{inner}]"


def as_float64(name: str, value: object) -> Tensor:
    """``value`` as a float64 tensor (autograd history is kept); clear error if impossible."""
    try:
        tensor = torch.as_tensor(value)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} must be convertible to a tensor: {err}") from err
    if tensor.dtype == torch.bool or tensor.is_complex():
        raise ValueError(f"{name} must hold real numbers, got dtype {tensor.dtype}")
    return tensor.to(DTYPE)


def check_shape(name: str, tensor: Tensor, expected: tuple[int, ...], dims: str) -> None:
    """Raise ``ValueError`` unless ``tensor.shape == expected`` (``dims`` names the axes)."""
    if tuple(tensor.shape) != tuple(expected):
        raise ValueError(
            f"{name} must have shape {dims} = {list(expected)}, got {list(tensor.shape)}"
        )


def check_finite(name: str, tensor: Tensor) -> None:
    """Raise ``ValueError`` naming the first NaN or infinite entry of ``tensor``."""
    bad = ~torch.isfinite(tensor.detach())
    if bad.any():
        idx = _index(bad)
        raise ValueError(f"{name}{_fmt(idx)} = {tensor[idx].item()} is not finite")


def check_distributions(name: str, tensor: Tensor, tol: float = PROB_TOL) -> None:
    """Raise ``ValueError`` unless every slice ``tensor[..., :]`` is a probability distribution.

    The message names the array and the offending index, e.g.
    ``P[2, 1, :] sums to 0.9 ...`` or ``P[0, 1, 3] = -0.1 is negative``.
    """
    check_finite(name, tensor)
    t = tensor.detach()
    negative = t < 0
    if negative.any():
        idx = _index(negative)
        raise ValueError(
            f"{name}{_fmt(idx)} = {t[idx].item():.6g} is negative; probabilities must be >= 0"
        )
    sums = t.sum(dim=-1)
    off = (sums - 1).abs() > tol
    if off.any():
        idx = _index(off) if sums.dim() > 0 else ()
        raise ValueError(
            f"{name}{_fmt(idx, trailing_colon=True)} sums to {sums[idx].item():.12g}; "
            f"it must sum to 1 (within {tol:g})"
        )


@dataclass(frozen=True)
class FiniteMDP:
    """A finite discounted MDP with optional terminal states and reward distribution.

    Args:
        P: transition probabilities ``P[s, a, s']``, shape ``[S, A, S]``.
        R: expected rewards ``R[s, a, s']``, shape ``[S, A, S]``.
        d0: initial state distribution, shape ``[S]``.
        gamma: discount in ``[0, 1)``.
        terminal: bool ``[S]``, terminal (absorbing, zero-reward) states; default none.
        reward_values: optional support of the reward distribution, shape ``[K]``.
        reward_probs: optional ``Pr(r = reward_values[k] | s, a, s')``, shape
            ``[S, A, S, K]``; ``R`` must equal its mean.
        tol: tolerance of the "sums to 1" and "R is the mean" checks.

    Inputs are converted to float64 tensors (lists and numpy arrays are accepted;
    autograd history is kept). Invalid input raises ``ValueError`` naming the array
    and the first offending index.
    """

    P: Tensor
    R: Tensor
    d0: Tensor
    gamma: float
    terminal: Tensor | None = None
    reward_values: Tensor | None = None
    reward_probs: Tensor | None = None
    tol: float = field(default=PROB_TOL, repr=False)

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        P = as_float64("P", self.P)
        if P.dim() != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must have shape [S, A, S], got {list(P.shape)}")
        S, A = P.shape[0], P.shape[1]
        if S == 0 or A == 0:
            raise ValueError(f"P must have at least one state and one action, got {list(P.shape)}")
        check_distributions("P", P, self.tol)
        put("P", P)

        R = as_float64("R", self.R)
        check_shape("R", R, (S, A, S), "[S, A, S]")
        check_finite("R", R)
        put("R", R)

        d0 = as_float64("d0", self.d0)
        check_shape("d0", d0, (S,), "[S]")
        check_distributions("d0", d0, self.tol)
        put("d0", d0)

        try:
            gamma = float(self.gamma)
        except (TypeError, ValueError) as err:
            raise ValueError(f"gamma must be a number in [0, 1), got {self.gamma!r}") from err
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        put("gamma", gamma)

        if self.terminal is None:
            terminal = torch.zeros(S, dtype=torch.bool)
        else:
            terminal = torch.as_tensor(self.terminal)
            if terminal.dtype != torch.bool:
                raise ValueError(f"terminal must be a bool tensor, got dtype {terminal.dtype}")
            check_shape("terminal", terminal, (S,), "[S]")
        put("terminal", terminal)

        self._check_reward_distribution(S, A)

    def _check_reward_distribution(self, S: int, A: int) -> None:
        values, probs = self.reward_values, self.reward_probs
        if values is None and probs is None:
            return
        if values is None or probs is None:
            raise ValueError("reward_values and reward_probs must be given together")
        values = as_float64("reward_values", values)
        if values.dim() != 1 or values.shape[0] == 0:
            raise ValueError(
                f"reward_values must have shape [K] with K >= 1, got {list(values.shape)}"
            )
        check_finite("reward_values", values)
        probs = as_float64("reward_probs", probs)
        check_shape("reward_probs", probs, (S, A, S, values.shape[0]), "[S, A, S, K]")
        check_distributions("reward_probs", probs, self.tol)
        mean = probs @ values
        off = (mean - self.R).abs() > self.tol * max(1.0, float(values.abs().max()))
        if off.any():
            idx = _index(off.detach())
            raise ValueError(
                f"R{_fmt(idx)} = {self.R[idx].item():.12g} but the mean of the reward "
                f"distribution there is {mean[idx].item():.12g}; R must be the expected reward"
            )
        object.__setattr__(self, "reward_values", values)
        object.__setattr__(self, "reward_probs", probs)

    @classmethod
    def from_reward_distribution(
        cls,
        P: object,
        reward_values: object,
        reward_probs: object,
        d0: object,
        gamma: float,
        terminal: object = None,
    ) -> FiniteMDP:
        """Build an MDP whose ``R`` is the mean of the given reward distribution."""
        values = as_float64("reward_values", reward_values)
        probs = as_float64("reward_probs", reward_probs)
        if probs.dim() == 0 or values.dim() != 1 or probs.shape[-1] != values.shape[0]:
            raise ValueError(
                f"reward_probs must have shape [S, A, S, K] with K = len(reward_values), got "
                f"reward_probs {list(probs.shape)} and reward_values {list(values.shape)}"
            )
        return cls(P, probs @ values, d0, gamma, terminal, values, probs)

    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]

    def absorbing_dynamics(self) -> tuple[Tensor, Tensor]:
        """``(P, R)``, shapes ``[S, A, S]``, with terminal rows made zero-reward self-loops.

        This is the form every exact computation uses (see the module docstring).
        """
        if not self.terminal.any():
            return self.P, self.R
        S = self.n_states
        keep = (~self.terminal).to(DTYPE)[:, None, None]
        loops = torch.eye(S, dtype=DTYPE)[:, None, :].expand_as(self.P)
        P = self.P * keep + loops * (1 - keep)
        R = self.R * keep
        return P, R


def random_mdp(
    n_states: int,
    n_actions: int,
    *,
    gamma: float = 0.9,
    branching: int | None = None,
    n_terminal: int = 0,
    n_reward_values: int = 0,
    seed: int = 0,
) -> FiniteMDP:
    """A random finite MDP (seeded, reproducible across platforms up to torch's RNG).

    Args:
        n_states: ``S`` (including the terminal states).
        n_actions: ``A``.
        gamma: discount.
        branching: each non-terminal ``(s, a)`` reaches ``branching`` distinct
            successor states (chosen uniformly, weights ~ Dirichlet(1)); ``None``:
            all ``S`` states. Small values make many transitions impossible, which
            exercises the 0/0 case of the CoMDP's reward (eq. 7).
        n_terminal: the last ``n_terminal`` states are terminal (self-loops, reward 0).
        n_reward_values: if > 0, rewards get a finite distribution over that many
            values (~ N(0, 1)) with Dirichlet(1) probabilities per ``(s, a, s')``,
            and ``R`` is its mean; otherwise ``R ~ N(0, 1)`` (deterministic rewards).
        seed: seed of the ``torch.Generator`` used.

    ``d0`` is Dirichlet(1) over the non-terminal states. ``R`` is also drawn where
    ``P = 0`` (it must not matter there).
    """
    if n_terminal < 0 or n_terminal >= n_states:
        raise ValueError(
            f"n_terminal must be in [0, n_states), got {n_terminal} with n_states={n_states}"
        )
    if branching is None:
        branching = n_states
    if not 1 <= branching <= n_states:
        raise ValueError(f"branching must be in [1, n_states={n_states}], got {branching}")
    gen = torch.Generator().manual_seed(seed)
    S, A = n_states, n_actions
    live = S - n_terminal

    def dirichlet(shape: tuple[int, ...]) -> Tensor:
        x = -torch.log(torch.rand(shape, generator=gen, dtype=DTYPE).clamp_min(1e-300))
        return x / x.sum(dim=-1, keepdim=True)

    P = torch.zeros(S, A, S, dtype=DTYPE)
    for s in range(live):
        for a in range(A):
            successors = torch.randperm(S, generator=gen)[:branching]
            P[s, a, successors] = dirichlet((branching,))
    for s in range(live, S):
        P[s, :, s] = 1.0

    d0 = torch.zeros(S, dtype=DTYPE)
    d0[:live] = dirichlet((live,))
    terminal = torch.arange(S) >= live

    if n_reward_values > 0:
        values = torch.randn(n_reward_values, generator=gen, dtype=DTYPE).sort().values
        probs = dirichlet((S, A, S, n_reward_values))
        return FiniteMDP.from_reward_distribution(P, values, probs, d0, gamma, terminal)
    R = torch.randn(S, A, S, generator=gen, dtype=DTYPE)
    R[live:] = 0.0
    return FiniteMDP(P, R, d0, gamma, terminal)
