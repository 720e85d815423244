"""Exact evaluation and planning on a :class:`FiniteMDP`.

A policy of an MDP is a tensor ``policy[..., S, A]`` (leading batch axes are
allowed everywhere except in the planning functions). Every function here
checks it with the package's shared checker
(:func:`~coagents.comdp.validation.as_distributions`, at ``mdp.tol``): the
shape, no negative or non-finite entries, rows summing to 1; the message names
``policy`` and the offending row. Terminal states are absorbing with zero
reward (:meth:`FiniteMDP.absorbing_dynamics`), so their value is 0; rewards
enter only through ``mdp.weighted_R`` (``P * R``). Everything here is differentiable with
torch autograd in the policy (and in ``P``, ``R``, ``d0``), since it is built
from ``einsum`` and ``torch.linalg.solve``; as for every distribution in the
package, the policy's rows are renormalised, so the derivative is that of
``J(policy / policy.sum(-1))`` (exact along directions inside the simplex).
``gamma < 1`` is guaranteed by :class:`FiniteMDP`.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

from coagents.comdp.finite_mdp import DTYPE, FiniteMDP, as_float64, check_finite, check_mdp
from coagents.comdp.validation import as_distributions, check_int

ILL_CONDITIONED = 1e-6
"""Warn when ``cond(I - gamma P_pi) * eps`` (a bound on the solve's relative error) exceeds this."""


def _warn_if_ill_conditioned(mdp: FiniteMDP, matrix: Tensor, steps: Tensor, where: str) -> None:
    """Warn when ``matrix = I - gamma P_pi`` is too ill-conditioned for float64.

    ``steps = matrix^-1 1_live`` is each state's discounted expected number of steps
    before termination; its maximum is the inf-norm of the inverse of the live
    block of ``matrix`` (a non-negative matrix), so ``(1 + gamma) max(steps)`` is
    that block's condition number (terminal rows are exact: ``V = 0`` there). It
    is at most ``(1 + gamma) / (1 - gamma)`` and large only when ``gamma`` is near
    1 and the policy rarely terminates: then the values, of size ``1 / (1 -
    gamma)``, carry a relative error up to about ``cond * eps``.
    """
    cond = (1 + mdp.gamma) * float(steps.detach().abs().max()) if steps.numel() else 0.0
    bound = cond * torch.finfo(DTYPE).eps
    if not bound <= ILL_CONDITIONED:  # (also NaN/inf)
        warnings.warn(
            f"{where}: I - gamma P_pi is ill-conditioned (condition number ~{cond:.3g} at "
            f"gamma = {mdp.gamma!r}; the policy rarely reaches a terminal state): the result "
            f"may have a relative error up to ~{bound:.2g} in float64. Use a smaller gamma "
            "or terminal states",
            RuntimeWarning,
            stacklevel=3,
        )


def _live_ones(mdp: FiniteMDP, batch_shape: torch.Size) -> Tensor:
    """``1`` on non-terminal states, ``0`` on terminal ones, shape ``[..., S, 1]``."""
    return (~mdp.terminal).to(DTYPE).expand(*batch_shape, mdp.n_states).unsqueeze(-1)


def check_policy(mdp: FiniteMDP, policy: object, *, batch: bool = True) -> Tensor:
    """``policy[..., S, A]`` checked against ``mdp`` (shape, entries, rows; ``mdp.tol``).

    Returns the float64 policy with rows renormalised. ``batch=False``: exactly ``[S, A]``.
    """
    check_mdp(mdp)
    return as_distributions(
        "policy", policy, (mdp.n_states, mdp.n_actions), "[S, A]", tol=mdp.tol, batch=batch
    )


def policy_dynamics(mdp: FiniteMDP, policy: Tensor) -> tuple[Tensor, Tensor]:
    """The Markov chain a policy induces: ``P_pi[..., S, S]`` and expected reward ``r_pi[..., S]``.

    ``P_pi[s, s'] = sum_a policy[s, a] P[s, a, s']`` and
    ``r_pi[s] = sum_{a, s'} policy[s, a] P[s, a, s'] R[s, a, s']`` (absorbing terminals).
    """
    policy = check_policy(mdp, policy)
    P, PR = mdp.absorbing_dynamics()
    P_pi = torch.einsum("...sa,sax->...sx", policy, P)
    r_pi = torch.einsum("...sa,sax->...s", policy, PR)
    return P_pi, r_pi


def evaluate_policy(mdp: FiniteMDP, policy: Tensor) -> Tensor:
    """``V^policy[..., S]`` by one linear solve: ``(I - gamma P_pi) V = r_pi`` (eq. 2)."""
    P_pi, r_pi = policy_dynamics(mdp, policy)
    eye = torch.eye(mdp.n_states, dtype=DTYPE)
    matrix = eye - mdp.gamma * P_pi
    # one factorisation, two right-hand sides: r_pi, and 1 on live states (for the warning)
    rhs = torch.cat([r_pi.unsqueeze(-1), _live_ones(mdp, r_pi.shape[:-1])], dim=-1)
    solution = torch.linalg.solve(matrix, rhs)
    _warn_if_ill_conditioned(mdp, matrix, solution[..., 1], "evaluate_policy")
    return solution[..., 0]


def action_values(mdp: FiniteMDP, V: Tensor) -> Tensor:
    """Action values ``Q[..., S, A]`` of state values ``V[..., S]``.

    ``Q[s, a] = sum_{s'} P[s, a, s'] (R[s, a, s'] + gamma V[s'])`` (absorbing terminals).
    """
    check_mdp(mdp)
    V = as_float64("V", V)
    if V.dim() < 1 or V.shape[-1] != mdp.n_states:
        raise ValueError(f"V must have shape [..., S] = [..., {mdp.n_states}], got {list(V.shape)}")
    check_finite("V", V)
    P, PR = mdp.absorbing_dynamics()
    return PR.sum(-1) + mdp.gamma * torch.einsum("sax,...x->...sa", P, V)


def expected_return(mdp: FiniteMDP, policy: Tensor) -> Tensor:
    """``J = sum_s d0(s) V(s)`` (eq. 1's objective), shape ``[...]``."""
    return evaluate_policy(mdp, policy) @ mdp.d0


def state_distributions(mdp: FiniteMDP, policy: Tensor, n_steps: int) -> Tensor:
    """``d_t(s) = Pr(s_t = s)`` for ``t = 0..n_steps``, shape ``[n_steps + 1, S]``.

    (The ``d^t`` of Lemma 2; mass that entered a terminal state stays there.)
    """
    policy = check_policy(mdp, policy, batch=False)
    n_steps = check_int("n_steps", n_steps, 0)
    P_pi, _ = policy_dynamics(mdp, policy)
    out = [mdp.d0]
    for _ in range(n_steps):
        out.append(out[-1] @ P_pi)
    return torch.stack(out)


def discounted_state_distribution(mdp: FiniteMDP, policy: Tensor) -> Tensor:
    """``d(s) = sum_t gamma^t Pr(s_t = s)``, shape ``[..., S]`` (sums to ``1 / (1 - gamma)``).

    Solves ``d (I - gamma P_pi) = d0``. Multiply by ``1 - gamma`` for a
    probability distribution. ``J = d . r_pi``.
    """
    P_pi, _ = policy_dynamics(mdp, policy)
    eye = torch.eye(mdp.n_states, dtype=DTYPE)
    matrix = eye - mdp.gamma * P_pi
    with torch.no_grad():
        steps = torch.linalg.solve(matrix, _live_ones(mdp, P_pi.shape[:-2])).squeeze(-1)
    _warn_if_ill_conditioned(mdp, matrix, steps, "discounted_state_distribution")
    d0 = mdp.d0.expand(*P_pi.shape[:-1]).unsqueeze(-1)
    return torch.linalg.solve(matrix.transpose(-1, -2), d0).squeeze(-1)


def greedy_actions(Q: Tensor) -> Tensor:
    """``argmax_a Q[s, a]`` (lowest index among exact ties), long ``[S]``."""
    return Q.argmax(dim=-1)


def _check_iteration_limits(tol: float, max_iter: int) -> None:
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    check_int("max_iter", max_iter, 1)


def value_iteration(
    mdp: FiniteMDP, tol: float = 1e-12, max_iter: int = 100_000
) -> tuple[Tensor, Tensor]:
    """Optimal values ``V*[S]`` and a greedy optimal deterministic policy (long ``[S]``).

    Iterates ``V <- max_a Q(V)`` until the sup-norm change is below ``tol``; the
    returned ``V`` is then within ``tol * gamma / (1 - gamma)`` of ``V*``.
    Raises ``RuntimeError`` if it has not converged after ``max_iter`` sweeps.
    """
    check_mdp(mdp)
    _check_iteration_limits(tol, max_iter)
    V = torch.zeros(mdp.n_states, dtype=DTYPE)
    for _ in range(max_iter):
        V_new = action_values(mdp, V).max(dim=-1).values
        if (V_new - V).abs().max() < tol:
            return V_new, greedy_actions(action_values(mdp, V_new))
        V = V_new
    raise RuntimeError(f"value iteration did not converge to {tol:g} in {max_iter} sweeps")


def policy_iteration(mdp: FiniteMDP, max_iter: int = 10_000) -> tuple[Tensor, Tensor]:
    """Optimal values ``V*[S]`` and an optimal deterministic policy (long ``[S]``), exactly.

    Howard's policy iteration from "action 0 everywhere": exact evaluation, then
    greedy improvement, changing an action only where it improves ``Q`` by more
    than ``1e-12`` (so ties cannot make it cycle).
    """
    check_mdp(mdp)
    _check_iteration_limits(1.0, max_iter)
    actions = torch.zeros(mdp.n_states, dtype=torch.long)
    rows = torch.arange(mdp.n_states)
    for _ in range(max_iter):
        V = evaluate_policy(mdp, torch.nn.functional.one_hot(actions, mdp.n_actions).to(DTYPE))
        Q = action_values(mdp, V)
        best = greedy_actions(Q)
        improves = Q[rows, best] > Q[rows, actions] + 1e-12
        if not improves.any():
            return V, actions
        actions = torch.where(improves, best, actions)
    raise RuntimeError(f"policy iteration did not stop in {max_iter} iterations")
