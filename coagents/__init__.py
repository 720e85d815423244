"""Coagent networks in PyTorch (Thomas & Barto, "Conjugate Markov Decision Processes", 2011).

The public classes are importable from the top level::

    from coagents import CoagentNetwork, Wire, QLambda, TDCritic, BernoulliActor, BasisNode

Each lives in its own module (``coagents.network``, ``coagents.units``,
``coagents.nodes``, ...), which is loaded on first use, so ``import coagents``
stays cheap for code that needs only part of the toolkit.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS = {
    # networks and their wiring
    "CoagentNetwork": "coagents.network",
    "Wire": "coagents.network",
    "UnusedNodeWarning": "coagents.network",
    "ActionBoundsWarning": "coagents.spaces",
    "GenericNetwork": "coagents.generic",
    "APCASchedule": "coagents.apca",
    # the node interface
    "Node": "coagents.node",
    "OutputSpec": "coagents.node",
    "BuildContext": "coagents.node",
    "Learner": "coagents.learner",
    # learning units
    "Population": "coagents.units",
    "QLambda": "coagents.units",
    "TDCritic": "coagents.units",
    "BernoulliActor": "coagents.units",
    "SoftmaxActor": "coagents.units",
    "GaussianActor": "coagents.units",
    # structural nodes
    "BasisNode": "coagents.nodes",
    "Concat": "coagents.nodes",
    "Multiplexer": "coagents.nodes",
    "OneHot": "coagents.nodes",
    "RandomFeatures": "coagents.nodes",
    # per-unit hyperparameter distributions
    "Fixed": "coagents.hyper",
    "Uniform": "coagents.hyper",
    "LogUniform": "coagents.hyper",
    "Choice": "coagents.hyper",
    # environments as tensors
    "make_vector_env": "coagents.vector_env",
    "TorchVectorEnv": "coagents.vector_env",
    # the paper's baselines
    "KohlStone": "coagents.baselines",
    "NaturalActorCritic": "coagents.baselines",
}

__all__ = [  # (a literal list, for tools that read it without running this file)
    "APCASchedule",
    "ActionBoundsWarning",
    "BasisNode",
    "BernoulliActor",
    "BuildContext",
    "Choice",
    "CoagentNetwork",
    "Concat",
    "Fixed",
    "GaussianActor",
    "GenericNetwork",
    "KohlStone",
    "Learner",
    "LogUniform",
    "Multiplexer",
    "NaturalActorCritic",
    "Node",
    "OneHot",
    "OutputSpec",
    "Population",
    "QLambda",
    "RandomFeatures",
    "SoftmaxActor",
    "TDCritic",
    "TorchVectorEnv",
    "Uniform",
    "UnusedNodeWarning",
    "Wire",
    "make_vector_env",
]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'coagents' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs: the same names, imported eagerly
    from coagents.apca import APCASchedule
    from coagents.baselines import KohlStone, NaturalActorCritic
    from coagents.generic import GenericNetwork
    from coagents.hyper import Choice, Fixed, LogUniform, Uniform
    from coagents.learner import Learner
    from coagents.network import CoagentNetwork, Wire
    from coagents.node import BuildContext, Node, OutputSpec
    from coagents.nodes import BasisNode, Concat, Multiplexer, OneHot, RandomFeatures
    from coagents.units import (
        BernoulliActor,
        GaussianActor,
        Population,
        QLambda,
        SoftmaxActor,
        TDCritic,
    )
    from coagents.vector_env import TorchVectorEnv, make_vector_env
