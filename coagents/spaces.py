"""Between Gymnasium spaces and node output specs."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces

from coagents.node import OutputSpec

#: what to do about an observation space a network cannot read
FLATTEN_HINT = (
    " (a Dict or Tuple space: wrap the env in gymnasium.wrappers.FlattenObservation, e.g. in "
    "the entry point your module registers)"
)


def spec_from_space(space: spaces.Space) -> OutputSpec:
    """The :class:`OutputSpec` of observations from ``space`` (one replica).

    ``Box`` gives a real spec with its bounds; ``Discrete(n, start)`` a discrete
    spec of shape ``(1,)`` (values in ``[0, n)``: :class:`~coagents.vector_env.TorchVectorEnv`
    subtracts ``start``); ``MultiBinary(n)`` a discrete spec of shape ``(n,)``.
    """
    if isinstance(space, spaces.Box):
        low = torch.as_tensor(np.asarray(space.low, dtype=np.float64)).flatten()
        high = torch.as_tensor(np.asarray(space.high, dtype=np.float64)).flatten()
        return OutputSpec(tuple(space.shape), low=low, high=high)
    if isinstance(space, spaces.Discrete):
        return OutputSpec((1,), n_actions=int(space.n))
    if isinstance(space, spaces.MultiBinary):
        return OutputSpec(tuple(int(d) for d in np.atleast_1d(space.n)), n_actions=2)
    raise TypeError(
        f"unsupported observation space {space}; expected Box, Discrete or MultiBinary"
        + FLATTEN_HINT
    )


def check_action_space(spec: OutputSpec, space: spaces.Space, who: str) -> None:
    """Raise ``ValueError`` unless outputs of ``spec`` are valid actions of ``space``."""
    if isinstance(space, spaces.Discrete):
        ok = spec.n_actions == int(space.n) and spec.numel == 1
        want = f"one discrete value in [0, {int(space.n)})"  # (the env gets it plus start)
    elif isinstance(space, spaces.MultiBinary):
        shape = tuple(int(d) for d in np.atleast_1d(space.n))
        ok = spec.n_actions == 2 and spec.shape == shape
        want = f"binary {shape}"
    elif isinstance(space, spaces.Box):
        ok = spec.n_actions is None and spec.numel == int(np.prod(space.shape))
        want = f"real {tuple(space.shape)}"
    else:
        raise TypeError(f"{who}: unsupported action space {space}")
    if not ok:
        raise ValueError(
            f"{who}: its output is {spec.describe()} but the action space {space} needs {want}"
        )
