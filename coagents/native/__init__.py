"""Fused CPU kernels for the unit populations, and the choice of when to use them.

The populations with a native path (:class:`~coagents.units.QLambda` with
epsilon-greedy exploration, :class:`~coagents.units.TDCritic`,
:class:`~coagents.units.BernoulliActor`) take ``kernel=`` (so do
:class:`~coagents.units.SoftmaxActor` and :class:`~coagents.units.GaussianActor`,
which have none):

- ``"auto"`` (default): the C kernels of :mod:`coagents.native.library` when
  the population lives on the CPU in float32 and the kernels could be built,
  else the eager torch code;
- ``"native"``: the kernels, or a clear error at build time saying why not;
- ``"eager"``: always the torch code (the reference the kernels are tested
  against; it also runs on CUDA and in float64).

Both paths compute the same rules; they differ in float rounding only (the
order of the sums in dot products, the sigmoid's exponential), and
``tests/test_native.py`` holds them to ``1e-5`` relative. How the kernels are
built, the deferred Q(lambda) update and the noise stream:
``docs/native.md``.
"""

from __future__ import annotations

import ctypes

import torch

from coagents.native.library import SIGNATURES, disabled, library, unavailable_reason

KERNELS = ("auto", "native", "eager")

__all__ = [
    "KERNELS",
    "as_kernel_input",
    "check_kernel",
    "contiguous_as",
    "disabled",
    "gates_as_bytes",
    "kernels",
    "library",
    "pointer",
    "resolve",
    "unavailable_reason",
]


class Kernels:
    """The kernel functions as attributes (``kernels().qlambda_step(...)``).

    Populations and networks keep this handle rather than the ``ctypes``
    library, which can be neither copied nor pickled: a deep copy shares the
    handle, and unpickling (``torch.load`` of a whole module, in this or
    another process) looks the kernels up again there, falling back to the
    eager code where they cannot be built.
    """

    def __init__(self, lib: ctypes.CDLL) -> None:
        for name in SIGNATURES:
            setattr(self, name, getattr(lib, name))

    def __reduce__(self):
        return (kernels, ())

    def __copy__(self) -> Kernels:
        return self

    def __deepcopy__(self, memo) -> Kernels:
        return self


_handle: Kernels | None = None


def kernels() -> Kernels | None:
    """This process's handle on the kernels (built on first use), or ``None``."""
    global _handle
    if _handle is None:
        lib = library()
        if lib is not None:
            _handle = Kernels(lib)
    return _handle


def pointer(tensor: torch.Tensor | None) -> int | None:
    """A kernel argument: the data pointer of a contiguous tensor, ``None`` for absent."""
    return None if tensor is None else tensor.data_ptr()


def contiguous_as(tensor: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``tensor`` as a contiguous ``dtype`` tensor (itself when it already is)."""
    # checks first: a no-op ``.to()`` still costs a microsecond on this hot path
    if tensor.dtype != dtype or not tensor.is_contiguous():
        tensor = tensor.to(dtype).contiguous()
    return tensor


def gates_as_bytes(active: torch.Tensor | None, unit_shape: tuple[int, ...]) -> torch.Tensor | None:
    """Credit gates (bool, broadcastable to ``[B, *unit_shape]``) as contiguous bool ``[B, n]``."""
    if active is None:
        return None
    B = active.shape[0]
    return contiguous_as(active, torch.bool).expand(B, *unit_shape).reshape(B, -1).contiguous()


def as_kernel_input(
    reward: torch.Tensor, done: torch.Tensor, mask: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``learn``'s per-replica arguments as the kernels read them: contiguous
    float32 rewards, bool ``done`` and ``mask``. Keep the results referenced
    until the kernel returns (a temporary copy could be freed before)."""
    reward, done = contiguous_as(reward, torch.float32), contiguous_as(done, torch.bool)
    return reward, done, None if mask is None else contiguous_as(mask, torch.bool)


def check_kernel(kernel: str, owner: str) -> str:
    if kernel not in KERNELS:
        raise ValueError(f"{owner}: kernel must be one of {list(KERNELS)}, got {kernel!r}")
    return kernel


def resolve(
    kernel: str, device: torch.device, dtype: torch.dtype, node: str, supported: bool = True
) -> Kernels | None:
    """The kernels a population should call, or ``None`` for the eager code.

    Args:
        kernel: the population's ``kernel`` setting.
        device, dtype: where its tensors live.
        node: the node's name, for the error message.
        supported: whether the population's configuration has a native path
            (e.g. softmax exploration has none).
    """
    if kernel == "eager":
        return None
    if not supported:
        problem = "its configuration has no native path"
    elif device.type != "cpu":
        problem = f"it runs on {device} (the kernels are CPU code)"
    elif dtype != torch.float32:
        problem = f"its dtype is {dtype} (the kernels are float32)"
    else:
        handle = kernels()
        if handle is not None:
            return handle
        problem = f"the kernels are unavailable: {unavailable_reason()}"
    if kernel == "native":
        raise ValueError(f"node '{node}': kernel='native' but {problem}; use kernel='auto'")
    return None
