"""Fixed random binary features: the paper's control experiment.

The paper's control replaces the 1000 learning feature coagents with "1000
random fixed features", and the agent then fails to learn. Our reading: each
feature is a fixed random linear threshold of the same input vector the
feature coagents read (the input plus a bias), ``f_i(x) = 1[w_i . x > 0]``
with ``w_i ~ N(0, std^2)`` drawn once per replica: the same family of
hyperplanes a Q(lambda) feature unit starts from (its greedy output is
``1[(w_1 - w_0) . x > 0]``), but never updated and without exploration noise.
"""

from __future__ import annotations

import torch

from coagents.node import BuildContext, Node, OutputSpec


class RandomFeatures(Node):
    """``n_features`` fixed random threshold features ``[B, d] -> [B, n]`` (long 0/1)."""

    def __init__(self, n_features: int = 1000, *, std: float = 1.0, bias: bool = True) -> None:
        super().__init__()
        if isinstance(n_features, bool) or not isinstance(n_features, int) or n_features < 1:
            raise ValueError(f"RandomFeatures: n_features must be an int >= 1, got {n_features!r}")
        if std <= 0:
            raise ValueError(f"RandomFeatures: std must be > 0, got {std}")
        self.n_features, self.std, self.bias = n_features, float(std), bool(bias)

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        d = sum(spec.features for spec in inputs) + int(self.bias)
        weight = (
            torch.randn(
                ctx.batch_size, self.n_features, d, generator=ctx.generator, dtype=torch.float64
            )
            * self.std
        )
        self.register_buffer("weight", weight.to(ctx.device, ctx.dtype))
        self.output = OutputSpec((self.n_features,), n_actions=2)
        return self.output

    def act(self, *inputs: torch.Tensor, noise=None) -> torch.Tensor:
        parts = [x.reshape(x.shape[0], -1).to(self.weight.dtype) for x in inputs]
        if self.bias:
            parts.append(
                torch.ones_like(parts[0][:, :1])
                if parts
                else torch.ones(self.batch_size, 1, device=self.weight.device)
            )
        x = torch.cat(parts, dim=1)
        return (torch.matmul(self.weight, x.unsqueeze(-1)).squeeze(-1) > 0).long()
