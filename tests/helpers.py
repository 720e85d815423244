"""Shared test helpers: building lone nodes and slicing replicas out of state."""

from __future__ import annotations

import torch

from coagents.node import BuildContext, OutputSpec


def build_node(
    node,
    in_features: int | list[OutputSpec],
    batch_size: int = 1,
    seed: int = 0,
    name: str = "node",
):
    """Build ``node`` for ``batch_size`` replicas reading ``in_features`` real inputs."""
    if isinstance(in_features, int):
        inputs = [OutputSpec((in_features,))] if in_features else []
    else:
        inputs = in_features
    ctx = BuildContext(
        batch_size, torch.device("cpu"), torch.float32, torch.Generator().manual_seed(seed), name
    )
    node.build(inputs, ctx)
    return node


def replica_state(module: torch.nn.Module, b: int) -> dict:
    """The state of replica ``b`` (every tensor sliced at ``b:b+1`` on its batch axis)."""
    out = {}
    for key, value in module.state_dict().items():
        if isinstance(value, torch.Tensor) and value.dim() > 0:
            out[key] = value[b : b + 1].clone()
        else:
            out[key] = value
    return out


def load_replica(target: torch.nn.Module, source: torch.nn.Module, b: int) -> None:
    """Copy replica ``b`` of ``source`` into the single-replica ``target``."""
    target.load_state_dict(replica_state(source, b))
