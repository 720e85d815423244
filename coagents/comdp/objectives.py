"""``J`` as a differentiable function of the softmax parameters (Theorem 3).

``rho = [theta, theta_c]`` with ``theta`` logits ``[S, U, A]`` (the agent,
``pi = softmax(theta)``) and ``theta_c`` logits ``[S, U]`` (the coagent,
``f = softmax(theta_c)``). Three objectives, each a scalar tensor that torch
autograd differentiates exactly (through ``torch.linalg.solve``):

* :func:`joint_return`: ``J_M(rho)``, the return on the base MDP when both act.
* :func:`augmented_return`: ``J_{M^A}(theta)``, the return on ``M^A`` whose dynamics
  hold the given ``f`` fixed (no gradient flows into ``f``).
* :func:`conjugate_return`: ``J_{M^C}(theta_c)``, the return on ``M^C`` whose
  dynamics hold the given ``pi`` fixed (no gradient flows into ``pi``).

Theorem 3: ``dJ_M/dtheta = dJ_{M^A}/dtheta`` (at ``f = softmax(theta_c)``) and
``dJ_M/dtheta_c = dJ_{M^C}/dtheta_c`` (at ``pi = softmax(theta)``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from coagents.comdp.conjugate import augmented_mdp, conjugate_mdp
from coagents.comdp.evaluation import expected_return
from coagents.comdp.finite_mdp import FiniteMDP, check_mdp
from coagents.comdp.policies import (
    check_agent_policy,
    check_coagent_policy,
    combined_policy,
    softmax_policy,
)
from coagents.comdp.validation import as_float64, check_shape_pattern


def check_logits(name: str, logits: object, shape: tuple[int | None, ...], dims: str) -> Tensor:
    """Logits as float64 of the given shape, with no NaN or ``+inf`` (``-inf``: probability 0)."""
    logits = as_float64(name, logits)
    check_shape_pattern(name, logits, shape, dims)
    bad = torch.isnan(logits.detach()) | (logits.detach() == float("inf"))
    if bad.any():
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"{name}{list(idx)} = {logits[idx].item()} is not a valid logit")
    dead = (logits.detach() == float("-inf")).all(dim=-1)
    if dead.any():  # its softmax is 0/0: no distribution
        idx = ", ".join(str(int(i)) for i in torch.nonzero(dead)[0])
        raise ValueError(
            f"{name}[{idx}, :] is all -inf; a row of logits needs a finite entry "
            "(-inf is probability 0)"
        )
    return logits


def joint_return(mdp: FiniteMDP, theta: Tensor, theta_c: Tensor) -> Tensor:
    """``J_M`` for ``pi = softmax(theta[S, U, A])`` and ``f = softmax(theta_c[S, U])``."""
    check_mdp(mdp)
    theta = check_logits("theta", theta, (mdp.n_states, None, mdp.n_actions), "[S, U, A]")
    theta_c = check_logits("theta_c", theta_c, (mdp.n_states, theta.shape[1]), "[S, U]")
    return expected_return(mdp, combined_policy(softmax_policy(theta), softmax_policy(theta_c)))


def augmented_return(mdp: FiniteMDP, theta: Tensor, f: Tensor) -> Tensor:
    """``J_{M^A}(theta) = sum_{s,u} d0(s) f(s, u) V_{M^A}(s, u)`` with ``f[S, U]`` held fixed."""
    check_mdp(mdp)
    f = check_coagent_policy(f, mdp.n_states, tol=mdp.tol)
    theta = check_logits("theta", theta, (mdp.n_states, f.shape[1], mdp.n_actions), "[S, U, A]")
    m_a = augmented_mdp(mdp, f.detach())
    pi = softmax_policy(theta)
    return expected_return(m_a, pi.reshape(-1, pi.shape[-1]))


def conjugate_return(mdp: FiniteMDP, pi: Tensor, theta_c: Tensor) -> Tensor:
    """``J_{M^C}(theta_c) = sum_s d0(s) V_{M^C}(s)`` with ``pi[S, U, A]`` held fixed."""
    check_mdp(mdp)
    pi = check_agent_policy(pi, mdp.n_states, None, mdp.n_actions, tol=mdp.tol)
    theta_c = check_logits("theta_c", theta_c, (mdp.n_states, pi.shape[1]), "[S, U]")
    return expected_return(conjugate_mdp(mdp, pi.detach()), softmax_policy(theta_c))
