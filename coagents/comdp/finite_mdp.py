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
  absorbing with zero reward. It is *not* a row of zeros: its rows ``P[s, a, :]``
  must still be distributions (a self-loop ``P[s, a, s] = 1`` is the natural
  choice; a zero row is rejected with a message saying so). Whatever they hold,
  every exact computation replaces them by a self-loop with reward 0
  (:meth:`FiniteMDP.absorbing_dynamics`). So ``V(s) = 0`` at terminal states, and
  the discounted state distribution puts the geometric tail ``sum_{t >= T}
  gamma^t`` of an episode that ended at time ``T`` on the terminal state it ended
  in (it always sums to ``1 / (1 - gamma)``). Sampled episodes stop on entering one.
* ``gamma = 1`` is not supported (``I - P_pi`` is singular: its rows sum to 0);
  it is rejected, as is any ``gamma`` outside ``[0, 1)``.
* ``weighted_R[s, a, s'] = P[s, a, s'] R[s, a, s']``, the un-normalised expected
  reward, is what every exact computation reads (never ``R`` alone): values,
  ``J`` and ``Q`` are linear in it. By default it is ``P * R``; the optional
  field ``PR`` overrides it, and
  :func:`~coagents.comdp.conjugate.conjugate_mdp` passes ``PR^C = sum_a pi P R``, which is
  linear in ``pi``, so derivatives in ``pi`` stay right where ``P^C = 0`` (there
  ``R^C`` is a 0/0 whose limit depends on the direction, and a derivative taken
  through ``P^C * R^C`` would be lost).
* Inputs are checked by :func:`~coagents.comdp.validation.as_distributions` (the
  checker every public function shares) and renormalised.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from coagents.comdp.validation import (  # noqa: F401  (re-exported: the package's checkers)
    DTYPE,
    PROB_TOL,
    _fmt,
    _index,
    as_distributions,
    as_float64,
    as_tensor,
    check_distributions,
    check_finite,
    check_gamma,
    check_int,
    check_shape,
    rounding_tol,
)

TERMINAL_HINT = (
    "a terminal state is not a row of zeros: give it a self-loop (P[s, a, s] = 1) "
    "and mark it in terminal"
)


@dataclass(frozen=True)
class FiniteMDP:
    """A finite discounted MDP with optional terminal states and reward distribution.

    Args:
        P: transition probabilities ``P[s, a, s']``, shape ``[S, A, S]``.
        R: expected rewards ``R[s, a, s']``, shape ``[S, A, S]``.
        d0: initial state distribution, shape ``[S]``.
        gamma: discount in ``[0, 1)`` (``gamma = 1`` is rejected).
        terminal: bool ``[S]``, terminal (absorbing, zero-reward) states; default none.
            Their rows of ``P`` must still be distributions (e.g. self-loops).
        reward_values: optional support of the reward distribution, shape ``[K]``.
        reward_probs: optional ``Pr(r = reward_values[k] | s, a, s')``, shape
            ``[S, A, S, K]``; ``R`` must equal its mean.
        tol: tolerance of the "sums to 1" and "R is the mean" checks (rows
            normalised in float32 are accepted at float32 rounding whatever ``tol``
            is; see :mod:`~coagents.comdp.validation`).
        PR: optional ``[S, A, S]`` override of ``P * R``, the un-normalised
            expected reward that exact computations read (:attr:`weighted_R`);
            ``None`` (default): ``P * R``. Give it when it has a better derivative
            than the product (as :func:`conjugate_mdp` does); it must equal
            ``P * R`` within ``tol``.

    Inputs are converted to float64 tensors (lists and numpy arrays are accepted;
    autograd history is kept), and ``P``, ``d0``, ``reward_probs`` are divided by
    their row sums. Invalid input raises ``ValueError`` naming the array and the
    first offending index.
    """

    P: Tensor
    R: Tensor
    d0: Tensor
    gamma: float
    terminal: Tensor | None = None
    reward_values: Tensor | None = None
    reward_probs: Tensor | None = None
    tol: float = field(default=PROB_TOL, repr=False)
    PR: Tensor | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        if isinstance(self.tol, (bool, str, bytes)):
            raise ValueError(f"tol must be a number in [0, 1), got {self.tol!r}")
        try:
            tol = float(self.tol)
        except (TypeError, ValueError) as err:
            raise ValueError(f"tol must be a number in [0, 1), got {self.tol!r}") from err
        if not 0 <= tol < 1:  # (1 or more: a row summing to 2 would pass, renormalised)
            raise ValueError(f"tol must be a number in [0, 1), got {tol}")
        put("tol", tol)

        # the dtypes the inputs came in: the floor of the "R is the mean" and "PR = P R" checks
        dtypes = {"P": as_tensor("P", self.P).dtype, "R": as_tensor("R", self.R).dtype}
        P = as_float64("P", self.P)
        if P.dim() != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must have shape [S, A, S], got {list(P.shape)}")
        S, A = P.shape[0], P.shape[1]
        if S == 0 or A == 0:
            raise ValueError(f"P must have at least one state and one action, got {list(P.shape)}")
        P = as_distributions("P", self.P, (S, A, S), "[S, A, S]", tol=tol, hint=TERMINAL_HINT)
        put("P", P)

        R = as_float64("R", self.R)
        check_shape("R", R, (S, A, S), "[S, A, S]")
        check_finite("R", R)
        put("R", R)

        put("d0", as_distributions("d0", self.d0, (S,), "[S]", tol=tol))
        put("gamma", check_gamma(self.gamma))

        if self.terminal is None:
            terminal = torch.zeros(S, dtype=torch.bool)
        else:
            terminal = torch.as_tensor(self.terminal)
            if terminal.dtype != torch.bool:
                raise ValueError(f"terminal must be a bool tensor, got dtype {terminal.dtype}")
            check_shape("terminal", terminal, (S,), "[S]")
        put("terminal", terminal)

        self._check_reward_distribution(S, A, dtypes)
        self._check_PR(S, A, dtypes)

    def _rounding_allowance(self, dtypes: list[torch.dtype], n_terms: int) -> float:
        """``max(tol, rounding_tol(least precise of dtypes and float64, n_terms))``.

        The floor of the "R is the mean" and "PR = P R" checks: ``n_terms``
        roundings in the least precise dtype among the inputs compared (as the
        "sums to 1" checks have), so ``tol = 0`` or float32 inputs do not turn one
        ulp of rounding into an error.
        """
        floor = max(rounding_tol(d, n_terms) for d in [*dtypes, DTYPE])
        return max(self.tol, floor)

    def _reward_scale(self) -> float:
        """``max(1, max |R|)``: the scale of the "R is the mean" and "PR = P R" checks."""
        scale = float(self.R.detach().abs().max()) if self.R.numel() else 0.0
        if self.reward_values is not None:
            scale = max(scale, float(self.reward_values.detach().abs().max()))
        return max(1.0, scale)

    def _check_reward_distribution(self, S: int, A: int, dtypes: dict) -> None:
        values, probs = self.reward_values, self.reward_probs
        if values is None and probs is None:
            return
        if values is None or probs is None:
            raise ValueError("reward_values and reward_probs must be given together")
        dtypes = dtypes | {
            "reward_values": as_tensor("reward_values", values).dtype,
            "reward_probs": as_tensor("reward_probs", probs).dtype,
        }
        values = as_float64("reward_values", values)
        if values.dim() != 1 or values.shape[0] == 0:
            raise ValueError(
                f"reward_values must have shape [K] with K >= 1, got {list(values.shape)}"
            )
        check_finite("reward_values", values)
        K = values.shape[0]
        probs = as_distributions("reward_probs", probs, (S, A, S, K), "[S, A, S, K]", tol=self.tol)
        object.__setattr__(self, "reward_values", values)
        object.__setattr__(self, "reward_probs", probs)
        mean = probs @ values
        # K products summed, plus the renormalisation of probs and the rounding of R
        allowed = self._rounding_allowance(
            [dtypes[n] for n in ("R", "reward_values", "reward_probs")], 2 * K + 2
        )
        off = (mean - self.R).detach().abs() > allowed * self._reward_scale()
        if off.any():
            idx = _index(off.detach())
            raise ValueError(
                f"R{_fmt(idx)} = {self.R[idx].item():.12g} but the mean of the reward "
                f"distribution there is {mean[idx].item():.12g}; R must be the expected reward"
            )

    def _check_PR(self, S: int, A: int, dtypes: dict) -> None:
        if self.PR is None:  # stays None (so dataclasses.replace with a new R stays right)
            return
        product = self.P * self.R
        dtypes = dtypes | {"PR": as_tensor("PR", self.PR).dtype}
        PR = as_float64("PR", self.PR)
        check_shape("PR", PR, (S, A, S), "[S, A, S]")
        check_finite("PR", PR)
        # a product and a quotient apart (M^C's R^C = PR^C / P^C), in the inputs' dtypes
        allowed = self._rounding_allowance([dtypes[n] for n in ("P", "R", "PR")], 4)
        off = (PR - product).detach().abs() > allowed * self._reward_scale()
        if off.any():
            idx = _index(off)
            raise ValueError(
                f"PR{_fmt(idx)} = {PR[idx].item():.12g} but P * R there is "
                f"{product[idx].item():.12g}; PR must be the product of P and R "
                "(when replacing P or R of an MDP that has a PR, pass PR=None too)"
            )
        object.__setattr__(self, "PR", PR)

    @property
    def weighted_R(self) -> Tensor:
        """``P * R`` ``[S, A, S]`` (or the ``PR`` given): what exact computations read."""
        return self.P * self.R if self.PR is None else self.PR

    @classmethod
    def from_reward_distribution(
        cls,
        P: object,
        reward_values: object,
        reward_probs: object,
        d0: object,
        gamma: float,
        terminal: object = None,
        tol: float = PROB_TOL,
    ) -> FiniteMDP:
        """Build an MDP whose ``R`` is the mean of the given reward distribution."""
        values = as_float64("reward_values", reward_values)
        probs = as_float64("reward_probs", reward_probs)
        if probs.dim() == 0 or values.dim() != 1 or probs.shape[-1] != values.shape[0]:
            raise ValueError(
                f"reward_probs must have shape [S, A, S, K] with K = len(reward_values), got "
                f"reward_probs {list(probs.shape)} and reward_values {list(values.shape)}"
            )
        # validated here (at the dtype it came in) so that R is the mean of what is stored
        P_shape = tuple(as_float64("P", P).shape)
        probs = as_distributions(
            "reward_probs",
            reward_probs,
            # (a P of the wrong shape is reported by the constructor, which checks P first)
            (*P_shape, values.shape[0])
            if len(P_shape) == 3 and P_shape[0] == P_shape[2]
            else (None, None, None, values.shape[0]),
            "[S, A, S, K]",
            tol=tol,
        )
        return cls(P, probs @ values, d0, gamma, terminal, values, probs, tol)

    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]

    def absorbing_dynamics(self) -> tuple[Tensor, Tensor]:
        """``(P, PR)``, shapes ``[S, A, S]``, with terminal rows made zero-reward self-loops.

        ``PR`` is :attr:`weighted_R`, the un-normalised expected reward ``P * R``
        (see the module docstring); this is the form every exact computation uses.
        """
        if not self.terminal.any():
            return self.P, self.weighted_R
        S = self.n_states
        keep = (~self.terminal).to(DTYPE)[:, None, None]
        loops = torch.eye(S, dtype=DTYPE)[:, None, :].expand_as(self.P)
        P = self.P * keep + loops * (1 - keep)
        return P, self.weighted_R * keep


def check_mdp(mdp: object, name: str = "mdp") -> FiniteMDP:
    """``mdp`` if it is a :class:`FiniteMDP` (validated when built); a clear ``TypeError`` if not.

    Every public function of the package that takes an MDP calls this first.
    """
    if not isinstance(mdp, FiniteMDP):
        raise TypeError(f"{name} must be a FiniteMDP, got {type(mdp).__name__}")
    return mdp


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
    n_states = check_int("n_states", n_states, 1)
    n_actions = check_int("n_actions", n_actions, 1)
    n_terminal = check_int("n_terminal", n_terminal, 0)
    n_reward_values = check_int("n_reward_values", n_reward_values, 0)
    if branching is not None:
        branching = check_int("branching", branching, 1)
    seed = check_int("seed", seed, -(2**63))  # (torch takes negative seeds too)
    gamma = check_gamma(gamma)
    if n_terminal >= n_states:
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
