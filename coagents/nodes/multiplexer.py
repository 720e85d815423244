"""The multiplexer of the paper's Figure 1: one node's discrete output selects
which of several populations' outputs passes on.

Two wirings are accepted, both with the selector first:

- ``inputs: [selector, grouped]`` where ``grouped`` has shape ``[B, G, ...]``
  (e.g. one population of ``(10, 50)`` units: ten motor primitives of 50
  actuators), output ``[B, ...]``;
- ``inputs: [selector, source_0, ..., source_{G-1}]``, sources of equal shape.

The selector must be discrete with ``G`` values and one entry per replica.

Credit gating (``gate_credit=True``, the default): a unit whose output was not
selected had no effect on the environment at that step, so its expected
policy-gradient term is zero; the network therefore tells each source which
of its units were selected, and those units alone add the step to their
eligibility traces. This lowers the variance of the unselected primitives'
updates without changing their expectation. ``gate_credit=False`` lets every
unit learn from every step.
"""

from __future__ import annotations

import torch

from coagents.node import BuildContext, Node, OutputSpec


class Multiplexer(Node):
    """Select one of ``G`` inputs (or groups) by a discrete selector."""

    def __init__(self, gate_credit: bool = True) -> None:
        super().__init__()
        self.gate_credit = bool(gate_credit)
        self.grouped = False
        self.n_groups = 0

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        if len(inputs) < 2:
            raise ValueError(
                f"node '{ctx.name}' (Multiplexer): inputs must be [selector, sources...], "
                f"got {len(inputs)} input(s)"
            )
        selector, sources = inputs[0], inputs[1:]
        if selector.n_actions is None or selector.numel != 1:
            raise ValueError(
                f"node '{ctx.name}' (Multiplexer): the selector (first input) must be one "
                f"discrete value per replica, got {selector.describe()}"
            )
        if len(sources) == 1:
            self.grouped = True
            grouped = sources[0]
            if len(grouped.shape) < 2:
                raise ValueError(
                    f"node '{ctx.name}' (Multiplexer): a single source must be grouped "
                    f"[G, ...], got shape {grouped.shape}"
                )
            self.n_groups = grouped.shape[0]
            out = OutputSpec(
                grouped.shape[1:], n_actions=grouped.n_actions, **_hull([grouped], self.n_groups)
            )
        else:
            self.n_groups = len(sources)
            first = sources[0]
            for i, spec in enumerate(sources[1:], start=1):
                if spec.shape != first.shape or spec.n_actions != first.n_actions:
                    raise ValueError(
                        f"node '{ctx.name}' (Multiplexer): source {i} is {spec.describe()} "
                        f"but source 0 is {first.describe()}; sources must match"
                    )
            out = OutputSpec(first.shape, n_actions=first.n_actions, **_hull(sources, 1))
        if selector.n_actions != self.n_groups:
            raise ValueError(
                f"node '{ctx.name}' (Multiplexer): the selector takes {selector.n_actions} "
                f"values but there are {self.n_groups} sources"
            )
        index = dict(device=ctx.device, dtype=torch.long)
        # the selections at the previous and the latest act (state for credit gating)
        self.register_buffer("selection_prev", torch.zeros(ctx.batch_size, **index))
        self.register_buffer("selection_cur", torch.zeros(ctx.batch_size, **index))
        self._replicas = torch.arange(ctx.batch_size, device=ctx.device)  # for indexing
        self._groups = torch.arange(self.n_groups, device=ctx.device)
        self.output = out
        return out

    def act(self, selector: torch.Tensor, *sources: torch.Tensor, noise=None) -> torch.Tensor:
        if not self.training:  # greedy mode: select, remember nothing
            return self.act_final(selector, *sources)
        choice = selector.reshape(-1)
        b = self._buffers
        b["selection_prev"], b["selection_cur"] = b["selection_cur"], choice
        stacked = sources[0] if self.grouped else torch.stack(sources, dim=1)
        return stacked[self._replicas, choice]  # [B, G, ...] -> [B, ...]

    def act_final(self, selector: torch.Tensor, *sources: torch.Tensor, noise=None):
        """The selected output, without recording the selection (no credit for it is due)."""
        stacked = sources[0] if self.grouped else torch.stack(sources, dim=1)
        return stacked[self._replicas, selector.reshape(-1)]

    def source_masks(self, source_specs: list[OutputSpec]) -> list[torch.Tensor] | None:
        """Which units of each source were selected at the previous ``act``.

        That is the step whose transition ``learn`` is about to update from.

        Returns one bool mask per source, of shape ``[B, *source.shape]``
        (expanded views), or ``None`` when credit gating is off.
        """
        if not self.gate_credit:
            return None
        choice = self.selection_prev
        if self.grouped:
            spec = source_specs[0]
            onehot = choice.unsqueeze(-1) == self._groups  # [B, G]; one_hot() would sync to check
            mask = onehot.view(*onehot.shape, *([1] * (len(spec.shape) - 1)))
            return [mask.expand(-1, *spec.shape)]
        return [
            (choice == g).view(-1, *([1] * len(spec.shape))).expand(-1, *spec.shape)
            for g, spec in enumerate(source_specs)
        ]


def _hull(sources: list[OutputSpec], groups: int) -> dict:
    """``low``/``high`` of the output ``[m]`` of real sources that all have bounds:
    the smallest low and largest high over the ``groups`` groups of each source and
    over the sources (whichever is selected stays inside them); else none."""
    if any(s.n_actions is not None or s.low is None or s.high is None for s in sources):
        return {}
    bounds = {}
    for side, pick in (("low", torch.amin), ("high", torch.amax)):
        rows = [
            torch.as_tensor(getattr(s, side), dtype=torch.float64).flatten()
            .expand(s.numel).reshape(groups, -1)
            for s in sources
        ]  # fmt: skip
        bounds[side] = pick(torch.cat(rows), dim=0)
    return bounds
