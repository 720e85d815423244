"""Checking and decoding actuator patterns: 0/1 arrays or tensors with 50 entries per room.

An action switches each of the 50 actuators on (``1``/``True``) or off
(``0``/``False``). Accepted element types are bool, any integer type and any
floating type; every value must be exactly ``0`` or ``1``. Anything else is
refused with an error saying what was expected:

* :class:`TypeError` for a wrong container or element type (strings, complex
  numbers, objects);
* :class:`ValueError` for a wrong shape or a value other than 0/1.

The numpy decoder serves the single room and returns a bool array; the torch
decoder serves the batched room, returns float32 ``0.0/1.0`` on the room's
device (what its matrix products consume) and makes the value check optional,
since it costs a few tensor operations and one device synchronisation.
"""

from __future__ import annotations

import numpy as np
import torch

from envs.room_config import N_ACTUATORS

_EXPECTED = f"a 0/1 array with {N_ACTUATORS} actuator entries (bool, integer or floating dtype)"

#: Torch element types accepted for actions.
TORCH_ACTION_DTYPES: frozenset[torch.dtype] = frozenset(
    {
        torch.bool,
        torch.uint8,
        torch.int8,
        torch.int16,
        torch.int32,
        torch.int64,
        torch.float16,
        torch.bfloat16,
        torch.float32,
        torch.float64,
    }
)


def active_from_numpy(action: object, batched: bool = False, name: str = "action") -> np.ndarray:
    """Check a numpy (or array-like) actuator pattern and return it as bools.

    Args:
        action: array-like of shape ``[50]`` (or ``[..., 50]`` if ``batched``)
            holding only 0 and 1.
        batched: accept any number of leading dimensions.
        name: what to call the argument in error messages.

    Returns:
        bool array of the same shape (``action`` itself if already bool).

    Raises:
        TypeError: not array-like, or an element type other than bool/int/float.
        ValueError: wrong shape, or a value other than 0/1.
    """
    if type(action) is not np.ndarray:
        given = type(action).__name__
        try:
            action = np.asarray(action)
        except (TypeError, ValueError) as err:
            raise TypeError(f"{name} must be {_EXPECTED}; could not convert it: {err}") from None
        if action.dtype.kind not in "biuf":
            raise TypeError(f"{name} must be {_EXPECTED}, got {given} of dtype {action.dtype}")
    kind = action.dtype.kind
    shape = action.shape
    if batched:
        if len(shape) < 1 or shape[-1] != N_ACTUATORS:
            raise ValueError(f"{name} must have shape [..., {N_ACTUATORS}], got {shape}")
    elif shape != (N_ACTUATORS,):
        raise ValueError(f"{name} must have shape ({N_ACTUATORS},), got {shape}")
    if kind == "b":
        return action
    if kind in "iu":
        # An integer array holds only 0/1 iff the bitwise OR of its entries is
        # 0 or 1 (a value >= 2 sets a higher bit, a negative one the sign bit).
        if action.size and not 0 <= np.bitwise_or.reduce(action, axis=None) <= 1:
            raise ValueError(f"{name} must hold only 0 and 1, got values {np.unique(action)}")
        return action != 0
    if kind == "f":
        on = action != 0
        if np.count_nonzero(on) != np.count_nonzero(action == 1):  # NaN counts as on, != 1
            raise ValueError(f"{name} must hold only 0 and 1, got values {np.unique(action)}")
        return on
    raise TypeError(f"{name} must be {_EXPECTED}, got dtype {action.dtype}")


def active_from_torch(
    actions: object,
    rows: int | None,
    device: torch.device,
    validate: bool = True,
    name: str = "actions",
) -> torch.Tensor:
    """Check a batch of actuator patterns and return it as float32 0/1 on ``device``.

    Args:
        actions: torch tensor or numpy array ``[rows, 50]`` (``[..., 50]`` if
            ``rows`` is ``None``) of a type in :data:`TORCH_ACTION_DTYPES`.
            A tensor on another device is copied to ``device``.
        rows: the required number of rows, or ``None`` for any leading shape.
        device: where the result lives.
        validate: also check that every value is 0 or 1 (three tensor
            operations and a synchronisation; bool input needs no check).
        name: what to call the argument in error messages.

    Returns:
        float32 tensor of the same shape on ``device``. It may *be* ``actions``
        (float32 input on ``device``): callers must not modify it in place.

    Raises:
        TypeError: neither a tensor nor a numpy array, or an unsupported dtype.
        ValueError: wrong shape, or (``validate``) a value other than 0/1.
    """
    if isinstance(actions, np.ndarray):
        if actions.dtype.kind not in "biuf":
            raise TypeError(f"{name} must be {_EXPECTED}, got numpy dtype {actions.dtype}")
        actions = torch.from_numpy(actions)
    elif not isinstance(actions, torch.Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor or numpy.ndarray ({_EXPECTED}), "
            f"got {type(actions).__name__}"
        )
    shape = actions.shape
    if rows is None:
        if len(shape) < 1 or shape[-1] != N_ACTUATORS:
            raise ValueError(f"{name} must have shape [..., {N_ACTUATORS}], got {tuple(shape)}")
    elif len(shape) != 2 or shape[0] != rows or shape[1] != N_ACTUATORS:
        raise ValueError(f"{name} must have shape ({rows}, {N_ACTUATORS}), got {tuple(shape)}")
    dtype = actions.dtype
    if dtype not in TORCH_ACTION_DTYPES:
        raise TypeError(f"{name} must be {_EXPECTED}, got dtype {dtype}")
    if actions.requires_grad:
        actions = actions.detach()
    if actions.device != device:
        actions = actions.to(device)
    values = actions.to(torch.float32)
    if validate and dtype is not torch.bool:
        # x * (x - 1) is zero exactly for x in {0, 1} (NaN and inf give nonzero).
        # Converting to float32 maps no integer other than 0 and 1 onto 0 or 1
        # and widens float16/bfloat16 exactly; only float64 could round (e.g.
        # 1 + 1e-12 to 1), so it is checked in its own precision.
        exact = actions if dtype is torch.float64 else values
        if bool((exact * (exact - 1)).any()):
            bad = torch.unique(exact[exact * (exact - 1) != 0])[:10].tolist()
            raise ValueError(f"{name} must hold only 0 and 1, got values such as {bad}")
    return values
