"""Populations of learning units, vectorised over units and replicas."""

from coagents.units.actor import BernoulliActor, SoftmaxActor
from coagents.units.base import Population
from coagents.units.critic import TDCritic
from coagents.units.gaussian import GaussianActor
from coagents.units.q_lambda import QLambda

__all__ = ["BernoulliActor", "GaussianActor", "Population", "QLambda", "SoftmaxActor", "TDCritic"]
