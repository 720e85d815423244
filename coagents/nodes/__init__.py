"""Structural network nodes: concatenation, multiplexer, bases, one-hot codes, fixed random
features."""

from coagents.nodes.basis import BasisNode
from coagents.nodes.concat import Concat
from coagents.nodes.multiplexer import Multiplexer
from coagents.nodes.one_hot import OneHot
from coagents.nodes.random_features import RandomFeatures

__all__ = ["BasisNode", "Concat", "Multiplexer", "OneHot", "RandomFeatures"]
