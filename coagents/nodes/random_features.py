"""Fixed random binary features: the paper's control experiment.

The paper's control replaces the 1000 learning feature coagents with "1000
random fixed features", and the agent then fails to learn. The paper does not
say what the features were; two readings are implemented:

- ``kind="hyperplane"``: each feature is a fixed random linear threshold of
  the same input vector the feature coagents read (the input plus a bias),
  ``f_i(x) = 1[w_i . x > 0]`` with ``w_i ~ N(0, std^2)`` drawn once per
  replica: the hyperplanes our feature coagents start from (a Q(lambda)
  feature unit's greedy output is ``1[(w_1 - w_0) . x > 0]``), frozen, without
  exploration noise. These are informative random projections of the state.
- ``kind="coin"``: each feature is a fair coin flipped afresh at every step,
  independent of the state: what 1000 feature coagents whose policies are
  fixed at a zero-initialised start (all Q values equal, ties broken at
  random) output. They carry no information about the state.

On the LIDAR room the hyperplane control learns almost as well as the coagent
network, while the coin control fails as the paper reports (the numbers are
in the README's results section); ``network=paper_cn_random_features`` is the
coin control, ``network=paper_cn_random_hyperplanes`` the other.

Greedy mode (``eval()``): hyperplanes are deterministic anyway; a coin has
no likelier side, so greedy coins output 0 (the lowest value, as tied greedy
Q units do) and draw nothing.
"""

from __future__ import annotations

import math

import torch

from coagents.node import BuildContext, Node, OutputSpec

KINDS = ("hyperplane", "coin")


class RandomFeatures(Node):
    """``n_features`` fixed random binary features ``[B, d] -> [B, n]`` (long 0/1).

    Args:
        n_features: number of features.
        kind: ``"hyperplane"`` (fixed thresholds of the input) or ``"coin"``
            (fair coins, ignoring the input); see the module docstring.
        std: standard deviation of the hyperplane weights.
        bias: append a constant 1 to the input of the hyperplanes.
    """

    def __init__(
        self, n_features: int = 1000, *, kind: str = "hyperplane", std: float = 1.0, bias=True
    ) -> None:
        super().__init__()
        if isinstance(n_features, bool) or not isinstance(n_features, int) or n_features < 1:
            raise ValueError(f"RandomFeatures: n_features must be an int >= 1, got {n_features!r}")
        if kind not in KINDS:
            raise ValueError(f"RandomFeatures: kind must be one of {list(KINDS)}, got {kind!r}")
        if not (math.isfinite(std) and std > 0):  # (NaN fails no comparison)
            raise ValueError(f"RandomFeatures: std must be a finite number > 0, got {std}")
        self.n_features, self.kind, self.std, self.bias = n_features, kind, float(std), bool(bias)
        self.stochastic = kind == "coin"

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        d = sum(spec.features for spec in inputs) + int(self.bias)
        shape = (ctx.batch_size, self.n_features, d if self.kind == "hyperplane" else 0)
        weight = torch.randn(shape, generator=ctx.generator, dtype=torch.float64) * self.std
        self.register_buffer("weight", weight.to(ctx.device, ctx.dtype))
        self.output = OutputSpec((self.n_features,), n_actions=2)
        return self.output

    def noise_shape(self) -> tuple[int, ...]:
        """``[B, n]`` uniform draws per step (``kind="coin"``; hyperplanes draw none)."""
        return (self.batch_size, self.n_features)

    def act(self, *inputs: torch.Tensor, noise=None) -> torch.Tensor:
        if self.kind == "coin":
            if not self.training:  # greedy mode: a fair coin has no likelier side; 0 (no draw)
                return torch.zeros(self.batch_size, self.n_features, dtype=torch.long,
                                   device=self.weight.device)  # fmt: skip
            if noise is None:
                noise = torch.rand(self.noise_shape(), device=self.weight.device)
            return (noise < 0.5).long()
        parts = [x.reshape(x.shape[0], -1).to(self.weight.dtype) for x in inputs]
        if self.bias:
            parts.append(
                torch.ones_like(parts[0][:, :1])
                if parts
                else torch.ones(self.batch_size, 1, device=self.weight.device)
            )
        x = torch.cat(parts, dim=1)
        return (torch.matmul(self.weight, x.unsqueeze(-1)).squeeze(-1) > 0).long()

    act_final = act  # no state: the same draw rule at the final inputs
