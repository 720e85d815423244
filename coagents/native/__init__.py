"""Fused CPU execution of networks: the one place where nodes run as C kernels.

The eager torch code of every node (:mod:`coagents.units`,
:mod:`coagents.nodes`) is the specification and runs alone on any device and
dtype. On the CPU in float32, a :class:`~coagents.network.CoagentNetwork`
runs its step as a *plan* (:mod:`coagents.native.fused`): every node whose
kind has a kernel (:mod:`coagents.native.bindings`) becomes an op of a C
plan that handles all of them for a range of trials in one pass, threads
splitting the trials; a node without a kernel runs its torch code between
the plan's segments. Which nodes are fused is decided when the plan is
bound, where every tensor handed to C is checked (shape, dtype, device,
contiguity), and checked again to be the same tensor before every call.

Populations take ``kernel=``:

- ``"auto"`` (default): fused when the network runs on the CPU in float32,
  the population's configuration has a kernel and the kernels could be
  built; else its eager code;
- ``"native"``: fused, or a clear error when the network is set up saying
  why not;
- ``"eager"``: always the torch code (the reference the kernels are tested
  against; it also runs on CUDA and in float64).

Both paths compute the same rules; they differ in float rounding only (the
order of the sums in dot products, the sigmoid's exponential), and
``tests/test_native.py`` holds them to ``1e-5`` relative. How to add a
kernel for a new node kind, the threads and the noise stream:
``docs/native.md``.
"""

from __future__ import annotations

import ctypes

import torch

from coagents.native.library import OPS, SIGNATURES, disabled, library, unavailable_reason

KERNELS = ("auto", "native", "eager")

__all__ = [
    "KERNELS",
    "Kernels",
    "check_kernel",
    "disabled",
    "fuse",
    "kernels",
    "library",
    "resolve",
    "unavailable_reason",
]


class Kernels:
    """The kernel library's functions as attributes, and its ops' addresses.

    Networks and noise streams keep this handle rather than the ``ctypes``
    library, which can be neither copied nor pickled: a deep copy shares the
    handle, and unpickling (``torch.load`` of a whole module, in this or
    another process) looks the kernels up again there, falling back to the
    eager code where they cannot be built.
    """

    def __init__(self, lib: ctypes.CDLL) -> None:
        for name in SIGNATURES:
            setattr(self, name, getattr(lib, name))
        #: op name -> the address of its C function
        self.ops = {name: ctypes.cast(getattr(lib, name), ctypes.c_void_p).value for name in OPS}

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


def check_kernel(kernel: str, owner: str) -> str:
    if kernel not in KERNELS:
        raise ValueError(f"{owner}: kernel must be one of {list(KERNELS)}, got {kernel!r}")
    return kernel


def resolve(
    kernel: str, device: torch.device, dtype: torch.dtype, node: str, supported: str | None = None
) -> Kernels | None:
    """The kernels a node should run on, or ``None`` for its eager code.

    Args:
        kernel: the node's ``kernel`` setting.
        device, dtype: where its tensors live.
        node: the node's name, for the error message.
        supported: ``None`` if the node's kind and configuration have a
            kernel, else why not (e.g. "softmax exploration has no kernel").

    Raises:
        ValueError: ``kernel="native"`` and the node cannot be fused.
    """
    if kernel == "eager":
        return None
    if supported is not None:
        problem = supported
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


def fuse(node, *, required: bool = False):
    """A population on its kernel alone, with the node's own calls (see :class:`FusedNode`).

    Returns ``node`` itself where it has no kernel (``required=False``).
    """
    from coagents.native.fused import FusedNode

    return FusedNode.wrap(node, required=required)
