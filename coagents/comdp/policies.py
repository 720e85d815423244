"""Policies of the agent and the coagent as tensors, and how they combine.

* The agent's policy ``pi(theta)(s, u, a) = Pr(a_t = a | s_t = s, u_t = u)``: ``[S, U, A]``.
* The coagent's probabilistic mapping ``f(s, u) = Pr(u_t = u | s_t = s)``: ``[S, U]``
  (a policy of the CoMDP).
* A policy of a plain MDP: ``[S, A]`` (or ``[..., S, A]`` for a batch).

Softmax parameterisations (used for Theorem 3): ``theta`` are logits ``[S, U, A]``
and ``theta_c`` logits ``[S, U]``; the softmax is over the last axis.

An agent that "sees only u" (the representation-discovery setting, where the
coagent's mapping is all the agent knows about the state) has ``pi(s, u, .) =
phi(u, .)`` for a table ``phi[U, A]``; :func:`u_only_agent_policy` expands it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from coagents.comdp.validation import (
    DTYPE,
    PROB_TOL,
    as_distributions,
    as_float64,
    as_tensor,
    check_int,
)


def check_agent_policy(
    pi: object,
    n_states: int | None = None,
    n_codes: int | None = None,
    n_actions: int | None = None,
    *,
    tol: float = PROB_TOL,
) -> Tensor:
    """``pi`` as a float64 ``[S, U, A]`` tensor whose rows ``pi[s, u, :]`` are distributions.

    ``None`` sizes are not checked. Returns the rows renormalised (see
    :func:`~coagents.comdp.validation.as_distributions`, the shared checker).
    """
    return as_distributions("pi", pi, (n_states, n_codes, n_actions), "[S, U, A]", tol=tol)


def check_coagent_policy(
    f: object, n_states: int | None = None, n_codes: int | None = None, *, tol: float = PROB_TOL
) -> Tensor:
    """``f`` as a float64 ``[S, U]`` tensor whose rows ``f[s, :]`` are distributions.

    Returns the rows renormalised (the shared checker).
    """
    return as_distributions("f", f, (n_states, n_codes), "[S, U]", tol=tol)


def softmax_policy(logits: Tensor) -> Tensor:
    """Softmax over the last axis (``theta[S, U, A] -> pi``, ``theta_c[S, U] -> f``)."""
    return torch.softmax(as_float64("logits", logits), dim=-1)


def combined_policy(pi: Tensor, f: Tensor, *, tol: float = PROB_TOL) -> Tensor:
    """The policy the pair induces on M: ``sum_u f(s, u) pi(s, u, a)``.

    Shapes: ``pi[S, U, A]``, ``f[S, U]`` -> ``[S, A]``. Both are checked by the
    shared checker (rows summing to 1 within ``tol``, no negative entries); a
    shape mismatch is an error naming both shapes.
    """
    pi = check_agent_policy(pi, tol=tol)
    S, U, _ = pi.shape
    f = as_tensor("f", f)
    f_shape = list(f.shape)
    if f_shape != [S, U]:
        raise ValueError(
            f"combined_policy: f must have shape [S, U] = [{S}, {U}] to match pi of shape "
            f"[S, U, A] = {list(pi.shape)}, got f of shape {f_shape}"
        )
    f = check_coagent_policy(f, S, U, tol=tol)
    return torch.einsum("su,sua->sa", f, pi)


def one_hot_policy(actions: Tensor, n_actions: int) -> Tensor:
    """Deterministic policy: ``actions`` (long ``[..., S]``) -> float64 ``[..., S, n_actions]``."""
    actions = as_tensor("actions", actions)
    if actions.dtype.is_floating_point or actions.dtype == torch.bool or actions.is_complex():
        raise ValueError(f"actions must be an integer tensor, got dtype {actions.dtype}")
    n_actions = check_int("n_actions", n_actions, 1)
    bad = (actions < 0) | (actions >= n_actions)
    if bad.any():
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(
            f"actions{list(idx)} = {int(actions[idx])} is not an action in [0, {n_actions})"
        )
    return torch.nn.functional.one_hot(actions.long(), n_actions).to(DTYPE)


def u_only_agent_policy(phi: Tensor, n_states: int, *, tol: float = PROB_TOL) -> Tensor:
    """An agent that ignores ``s``: ``phi[U, A] -> pi[S, U, A]`` with ``pi[s] = phi``.

    ``phi``'s rows are checked (within ``tol``) and renormalised by the shared checker.
    """
    n_states = check_int("n_states", n_states, 1)
    phi = as_distributions("phi", phi, (None, None), "[U, A]", tol=tol)
    return phi.unsqueeze(0).expand(n_states, *phi.shape).clone()
