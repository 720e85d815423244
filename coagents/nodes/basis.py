"""A network node that applies a fixed basis (:mod:`coagents.bases`) to its input."""

from __future__ import annotations

import torch

from coagents.bases import Basis
from coagents.node import BuildContext, Node, OutputSpec


class BasisNode(Node):
    """Fixed features of a bounded real input: ``[B, d] -> [B, m]``.

    Args:
        kind: ``"identity"``, ``"fourier"`` or ``"polynomial"``.
        order: the basis order ``n``.
        coupled: the full (coupled) Fourier basis instead of the uncoupled one.
        constant: for ``"identity"``, prepend a constant 1.
        low, high: the input bounds (a number or one per input); default: the
            bounds of the input (e.g. the environment's observation space),
            which must then be finite.
        out_of_bounds: ``"clip"`` (default) or ``"raise"``.
    """

    def __init__(
        self,
        kind: str = "identity",
        order: int = 1,
        *,
        coupled: bool = False,
        constant: bool = False,
        low=None,
        high=None,
        out_of_bounds: str = "clip",
    ) -> None:
        super().__init__()
        self.config = dict(
            kind=kind, order=order, coupled=coupled, constant=constant, out_of_bounds=out_of_bounds
        )
        self.low, self.high = low, high
        self.basis: Basis | None = None

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        if len(inputs) != 1 or inputs[0].n_actions is not None:
            raise ValueError(
                f"node '{ctx.name}' (BasisNode) needs exactly one real-valued input, got "
                + (", ".join(s.describe() for s in inputs) or "none")
            )
        spec = inputs[0]
        low = self.low if self.low is not None else spec.low
        high = self.high if self.high is not None else spec.high
        if low is None or high is None:
            raise ValueError(
                f"node '{ctx.name}' (BasisNode): its input has no known bounds; set low/high"
            )
        d = spec.features
        low = torch.as_tensor(low, dtype=torch.float64).flatten().expand(d)
        high = torch.as_tensor(high, dtype=torch.float64).flatten().expand(d)
        try:
            self.basis = Basis(low=low, high=high, **self.config).to(ctx.device, ctx.dtype)
        except ValueError as error:
            raise ValueError(f"node '{ctx.name}' (BasisNode): {error}") from None
        m = self.basis.n_features
        bounds = (-1.0, 1.0) if self.config["kind"] == "fourier" else (0.0, 1.0)
        self.output = OutputSpec(
            (m,),
            low=torch.full((m,), bounds[0], dtype=torch.float64),
            high=torch.full((m,), bounds[1], dtype=torch.float64),
        )
        return self.output

    def act(self, x: torch.Tensor, noise=None) -> torch.Tensor:
        return self.basis(x.reshape(x.shape[0], -1))

    act_final = act  # a pure function of its input

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.config.items())
