"""The paper's baselines (Section 8) as learners the trainer drives like a coagent network.

- :class:`KohlStone`: Kohl & Stone's (2004) finite-difference policy gradient ("K&S");
- :class:`NaturalActorCritic`: the natural actor-critic with LSTD-Q(lambda)
  (Peters & Schaal 2008, "NAC");
- :class:`RandomPolicy`: uniform actions over any (bounded) action space, the
  reference row of the results tables (``baseline=random``).

K&S and NAC act through Bernoulli-logistic actuators over a fixed basis
(:class:`BernoulliLogisticPolicy`), keep ``B`` independent replicas (trials)
in every tensor, and are selected with ``python train.py baseline=ks`` /
``baseline=nac`` (the random policy: ``baseline=random``).
``python -m coagents.baselines.sweep MULTIRUN_DIR`` ranks a finished parameter
sweep; ``python -m coagents.baselines.bench`` compares
their cost with the coagent network's. See docs/baselines.md.
"""

from coagents.baselines.ks import KohlStone, ks_step
from coagents.baselines.nac import NaturalActorCritic, lstdq_solve
from coagents.baselines.policy import BernoulliLogisticPolicy
from coagents.baselines.random_policy import RandomPolicy

__all__ = [
    "BernoulliLogisticPolicy",
    "KohlStone",
    "NaturalActorCritic",
    "RandomPolicy",
    "ks_step",
    "lstdq_solve",
]
