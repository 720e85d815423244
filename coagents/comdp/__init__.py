"""Exact Conjugate-MDP tools for finite MDPs (Thomas & Barto 2011, Sections 2-5 and appendix).

* :mod:`~coagents.comdp.finite_mdp`: :class:`FiniteMDP` (validated float64 tensors) and
  :func:`random_mdp`.
* :mod:`~coagents.comdp.validation`: the one input checker every public function
  uses (distributions: shape, entries, rows within ``tol`` or float32 rounding,
  renormalised; MDPs; ``gamma`` in ``[0, 1)``).
* :mod:`~coagents.comdp.policies`: agent ``pi[S, U, A]``, coagent ``f[S, U]``, softmax,
  :func:`combined_policy`.
* :mod:`~coagents.comdp.conjugate`: :func:`augmented_mdp` (``M^A``) and
  :func:`conjugate_mdp` (``M^C``, eqs. 6-7).
* :mod:`~coagents.comdp.evaluation`: policy evaluation, state distributions, ``J``,
  value and policy iteration.
* :mod:`~coagents.comdp.objectives`: ``J_M``, ``J_{M^A}``, ``J_{M^C}`` as differentiable
  functions of softmax logits (Theorem 3).
* :mod:`~coagents.comdp.search`: brute force over deterministic pairs.
* :mod:`~coagents.comdp.tabular` and :mod:`~coagents.comdp.training`: tabular
  Q-learning/Sarsa learners run by APCA(k) (Algorithm 1).
* ``python -m coagents.comdp``: the APCA(k) comparison table (``--example``: the walk-through).
"""

from coagents.comdp.conjugate import augmented_mdp, augmented_state, conjugate_mdp
from coagents.comdp.evaluation import (
    action_values,
    discounted_state_distribution,
    evaluate_policy,
    expected_return,
    policy_dynamics,
    policy_iteration,
    state_distributions,
    value_iteration,
)
from coagents.comdp.finite_mdp import FiniteMDP, random_mdp
from coagents.comdp.objectives import augmented_return, conjugate_return, joint_return
from coagents.comdp.policies import (
    combined_policy,
    one_hot_policy,
    softmax_policy,
    u_only_agent_policy,
)
from coagents.comdp.search import (
    BestPair,
    best_deterministic_coagent,
    best_deterministic_pair,
    best_pair_via_comdp,
    uniform_return,
)
from coagents.comdp.tabular import TabularQ
from coagents.comdp.training import APCAResult, run_apca

__all__ = [
    "APCAResult",
    "BestPair",
    "FiniteMDP",
    "TabularQ",
    "action_values",
    "augmented_mdp",
    "augmented_return",
    "augmented_state",
    "best_deterministic_coagent",
    "best_deterministic_pair",
    "best_pair_via_comdp",
    "combined_policy",
    "conjugate_mdp",
    "conjugate_return",
    "discounted_state_distribution",
    "evaluate_policy",
    "expected_return",
    "joint_return",
    "one_hot_policy",
    "policy_dynamics",
    "policy_iteration",
    "random_mdp",
    "run_apca",
    "softmax_policy",
    "state_distributions",
    "u_only_agent_policy",
    "uniform_return",
    "value_iteration",
]
