"""One-hot codes of discrete inputs: the tabular basis of a discrete observation."""

from __future__ import annotations

import torch

from coagents.node import BuildContext, Node, OutputSpec


class OneHot(Node):
    """Each entry of a discrete input as a one-hot vector: ``[B, k] -> [B, k n]``.

    For an input of ``k`` entries each taking ``n`` values (a ``Discrete(n)``
    observation: ``k = 1``; ``MultiBinary(k)``: ``n = 2``), entry ``i`` with
    value ``v`` sets output ``i n + v`` to 1 and the other ``n - 1`` of its
    block to 0: for ``Discrete(n)`` the table of states, so a linear unit on it
    is tabular. Real outputs in ``[0, 1]`` (the network's float dtype).
    """

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        if len(inputs) != 1 or inputs[0].n_actions is None:
            raise ValueError(
                f"node '{ctx.name}' (OneHot) needs exactly one discrete input, got "
                + (", ".join(s.describe() for s in inputs) or "none")
            )
        self.k, self.n = inputs[0].features, int(inputs[0].n_actions)
        self.dtype = ctx.dtype
        m = self.k * self.n
        self.output = OutputSpec(
            (m,), low=torch.zeros(m, dtype=torch.float64), high=torch.ones(m, dtype=torch.float64)
        )
        return self.output

    def act(self, x: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """``x`` ``[B, ...]`` long in ``[0, n)`` (``k`` entries) -> ``[B, k n]``."""
        index = x.reshape(x.shape[0], self.k).long()
        if bool(((index < 0) | (index >= self.n)).any()):
            bad = sorted({v for v in index.flatten().tolist() if not 0 <= v < self.n})
            raise ValueError(f"OneHot: its input's values must be in [0, {self.n}), got {bad[:8]}")
        out = torch.nn.functional.one_hot(index, self.n).to(self.dtype)
        return out.reshape(x.shape[0], self.k * self.n)

    act_final = act  # a pure function of its input

    def extra_repr(self) -> str:
        return f"k={getattr(self, 'k', None)}, n={getattr(self, 'n', None)}"
