"""Concatenation: the circles of the paper's Figure 1."""

from __future__ import annotations

import torch

from coagents.node import BuildContext, Node, OutputSpec


class Concat(Node):
    """Flatten every input and concatenate them along the feature axis.

    The output stays discrete (``torch.long``) when all inputs are discrete
    with the same number of values; otherwise it is real (the network's
    float dtype). Output ``[B, sum of input sizes]``.
    """

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        if not inputs:
            raise ValueError(f"node '{ctx.name}' (Concat) needs at least one input")
        kinds = {spec.n_actions for spec in inputs}
        self.n_actions = kinds.pop() if len(kinds) == 1 else None
        self.dtype = torch.long if self.n_actions is not None else ctx.dtype
        size = sum(spec.features for spec in inputs)
        low = high = None
        if self.n_actions is None and all(s.low is not None and s.high is not None for s in inputs):
            low = torch.cat([_bound(s, s.low) for s in inputs])
            high = torch.cat([_bound(s, s.high) for s in inputs])
        self.output = OutputSpec((size,), n_actions=self.n_actions, low=low, high=high)
        return self.output

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        return torch.cat([x.reshape(x.shape[0], -1).to(self.dtype) for x in inputs], dim=1)

    act_final = act  # a pure function of its inputs


def _bound(spec: OutputSpec, value: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(value, dtype=torch.float64).flatten().expand(spec.features)
