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

from coagents.comdp.finite_mdp import DTYPE, as_float64, check_distributions, check_shape


def check_agent_policy(pi: object, n_states: int, n_codes: int, n_actions: int) -> Tensor:
    """``pi`` as a float64 ``[S, U, A]`` tensor whose rows ``pi[s, u, :]`` are distributions."""
    pi = as_float64("pi", pi)
    check_shape("pi", pi, (n_states, n_codes, n_actions), "[S, U, A]")
    check_distributions("pi", pi)
    return pi


def check_coagent_policy(f: object, n_states: int, n_codes: int | None = None) -> Tensor:
    """``f`` as a float64 ``[S, U]`` tensor whose rows ``f[s, :]`` are distributions."""
    f = as_float64("f", f)
    if f.dim() != 2 or f.shape[0] != n_states or (n_codes is not None and f.shape[1] != n_codes):
        expected = f"[{n_states}, {'U' if n_codes is None else n_codes}]"
        raise ValueError(f"f must have shape [S, U] = {expected}, got {list(f.shape)}")
    check_distributions("f", f)
    return f


def softmax_policy(logits: Tensor) -> Tensor:
    """Softmax over the last axis (``theta[S, U, A] -> pi``, ``theta_c[S, U] -> f``)."""
    return torch.softmax(as_float64("logits", logits), dim=-1)


def combined_policy(pi: Tensor, f: Tensor) -> Tensor:
    """The policy the pair induces on M: ``sum_u f(s, u) pi(s, u, a)``.

    Shapes: ``pi[S, U, A]``, ``f[S, U]`` -> ``[S, A]``.
    """
    return torch.einsum("su,sua->sa", f, pi)


def one_hot_policy(actions: Tensor, n_actions: int) -> Tensor:
    """Deterministic policy: ``actions`` (long ``[..., S]``) -> float64 ``[..., S, n_actions]``."""
    return torch.nn.functional.one_hot(torch.as_tensor(actions), n_actions).to(DTYPE)


def u_only_agent_policy(phi: Tensor, n_states: int) -> Tensor:
    """An agent that ignores ``s``: ``phi[U, A] -> pi[S, U, A]`` with ``pi[s] = phi``."""
    phi = as_float64("phi", phi)
    return phi.unsqueeze(0).expand(n_states, *phi.shape).clone()
