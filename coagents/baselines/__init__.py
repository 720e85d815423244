"""The paper's baselines (Section 8) as learners the trainer drives like a coagent network.

- :class:`KohlStone`: Kohl & Stone's (2004) finite-difference policy gradient ("K&S");
- :class:`NaturalActorCritic`: the natural actor-critic with LSTD-Q(lambda)
  (Peters & Schaal 2008, "NAC").

Both act through Bernoulli-logistic actuators over a fixed basis
(:class:`BernoulliLogisticPolicy`), keep ``B`` independent replicas (trials)
in every tensor, and are selected with ``python train.py baseline=ks`` /
``baseline=nac``. ``python -m coagents.baselines.sweep MULTIRUN_DIR`` ranks a
finished parameter sweep; ``python -m coagents.baselines.bench`` compares
their cost with the coagent network's. See docs/baselines.md.
"""

from coagents.baselines.ks import KohlStone, ks_step
from coagents.baselines.nac import NaturalActorCritic, lstdq_solve
from coagents.baselines.policy import BernoulliLogisticPolicy

__all__ = [
    "BernoulliLogisticPolicy",
    "KohlStone",
    "NaturalActorCritic",
    "ks_step",
    "lstdq_solve",
]
