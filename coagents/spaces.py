"""Between Gymnasium spaces and node output specs.

**Box actions and their bounds** (one rule on every path): an action for a
``Box`` space reaches the env clipped to the space's bounds, whoever made it
(:meth:`coagents.vector_env.TorchVectorEnv.step`, the one place the trainer
steps an env: training and greedy evaluation alike), as Stable-Baselines3
clips a Gaussian policy's samples and Gymnasium's ``ClipAction`` wrapper
does. A learner whose declared output bounds (:class:`OutputSpec` ``low`` /
``high``) are missing or wider than the space's anywhere is not refused, but
:func:`check_action_space` warns (:class:`ActionBoundsWarning`) naming the
node, the entries and both bounds when the learner is set up for the space
or handed to the trainer: the env then sees other actions than the learner
emits. Bounds inside the space's (a narrower range, by choice) are silent.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from gymnasium import spaces

from coagents.node import OutputSpec

#: what to do about an observation space a network cannot read
FLATTEN_HINT = (
    " (a Dict or Tuple space: wrap the env in gymnasium.wrappers.FlattenObservation, e.g. in "
    "the entry point your module registers)"
)


class ActionBoundsWarning(UserWarning):
    """A learner's ``Box`` actions may leave the action space's bounds (they are clipped)."""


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
    if isinstance(space, spaces.Box):
        outside = outside_box(spec, space)
        if outside:
            warnings.warn(
                f"{who}: its declared bounds are not inside the bounds of the action space "
                f"{space} ({outside}); its actions are clipped to the space's bounds before "
                "each env.step, so where they lie outside, the env sees other values than the "
                "learner emits. To clip them in the network, give the output node bounds "
                "inside the space's (GaussianActor: low, high)",
                ActionBoundsWarning,
                stacklevel=3,
            )


def outside_box(spec: OutputSpec, space: spaces.Box, most: int = 4) -> str:
    """Where outputs of ``spec`` may leave ``space``'s bounds, as a phrase (``""``: nowhere).

    ``spec.low`` / ``spec.high`` (``[numel]`` or one number; ``None``: unbounded
    on that side) are compared, entry by entry of the flattened space, with
    ``space.low`` / ``space.high`` after a cast to the space's dtype (a float32
    space: a bound of 0.7 is float32's 0.69999999, as the space's own is); an
    integer space compares in float64. Lists the first ``most`` entries.
    """
    n = int(np.prod(space.shape))
    box_low = np.asarray(space.low, dtype=np.float64).reshape(n)
    box_high = np.asarray(space.high, dtype=np.float64).reshape(n)
    floating = np.issubdtype(space.dtype, np.floating)
    cast = np.dtype(space.dtype) if floating else np.dtype(np.float64)

    def declared(bound, unbounded: float) -> np.ndarray:
        if bound is None:
            return np.full(n, unbounded)
        values = torch.as_tensor(bound, dtype=torch.float64).flatten().numpy()
        return np.broadcast_to(values.astype(cast).astype(np.float64), (n,))

    low, high = declared(spec.low, -np.inf), declared(spec.high, np.inf)
    bad = np.flatnonzero((low < box_low) | (high > box_high))
    if bad.size == 0:
        return ""
    entries = "; ".join(
        f"entry {i}: declared [{low[i]:.6g}, {high[i]:.6g}], the space's "
        f"[{box_low[i]:.6g}, {box_high[i]:.6g}]"
        for i in bad[:most]
    )
    more = f"; and {bad.size - most} more entries" if bad.size > most else ""
    return entries + more
