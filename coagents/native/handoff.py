"""What a tensor must be before its memory is handed to C: checked in one place.

C sees a tensor as a data pointer and the layout the caller assumes, so a
tensor qualifies only when that pointer holds exactly its values:

- a plain ``torch.Tensor`` (or a subclass that has storage of its own; a
  *wrapper* subclass, e.g. one built with ``_make_wrapper_subclass``, has a
  null data pointer);
- on the CPU, of the dtype C reads, contiguous;
- without a lazy negation bit (``is_neg()``: its memory holds the negated
  values until the view is resolved);
- its storage non-null (a tensor of no elements aside).

:func:`ready` is the hot path's one test, for the tensors a caller passes
every step (it returns the pointer, 0 where the tensor does not qualify);
:func:`as_c_tensor` converts anything else (a copy where needed) and checks
the result, raising a ``TypeError`` that names the argument when no CPU
tensor can be made of it; :func:`ready_layout` is the test of a tensor of any
class (a node's parameter, at binding). Tensors the kernels allocate name
their dtype and device (``CPU``), so that ``torch.set_default_dtype`` or a
default device set by the caller never changes what C writes into.
"""

from __future__ import annotations

import torch

CPU = torch.device("cpu")


def ready(value, dtype: torch.dtype) -> int:
    """The data pointer of ``value`` if it can be handed to C as it is: a plain
    contiguous CPU tensor of ``dtype`` without a negation bit and with storage
    (its shape is the caller's to check); else 0."""
    if (
        type(value) is torch.Tensor
        and value.dtype is dtype
        and value.is_cpu
        and value.is_contiguous()
        and not value.is_neg()
    ):
        return value.data_ptr()  # (0 for a tensor without storage, e.g. a ZeroTensor)
    return 0


def as_c_tensor(value, dtype: torch.dtype, what: str) -> torch.Tensor:
    """``value`` (a tensor, an array, a number) as a tensor C can read: a contiguous CPU
    tensor of ``dtype`` whose memory holds its values (a copy where ``value`` is not one).

    Raises:
        TypeError: ``value`` has no storage of its own on the CPU (a wrapper subclass,
            a meta tensor) or is not numeric; the message names ``what``.
    """
    if not isinstance(value, torch.Tensor):
        try:
            value = torch.as_tensor(value)
        except (TypeError, ValueError, RuntimeError) as error:
            raise TypeError(f"{what} must be a tensor, got {type(value).__name__}") from error
    if value.layout is not torch.strided:
        raise TypeError(f"{what} must be a dense (strided) tensor, got layout {value.layout}")
    if value.device.type == "meta":
        raise TypeError(f"{what} is a meta tensor: it has no values to read")
    try:
        out = value.to(CPU, dtype).resolve_neg().contiguous()
    except (RuntimeError, TypeError) as error:
        raise TypeError(f"{what}: cannot make a CPU {dtype} tensor of it ({error})") from error
    if not ready_layout(out, dtype):  # (e.g. a ZeroTensor: no storage until materialised)
        out = out.clone(memory_format=torch.contiguous_format)
    if not (isinstance(out, torch.Tensor) and ready_layout(out, dtype)):
        raise TypeError(
            f"{what}: a {type(value).__name__} that gives no contiguous CPU {dtype} tensor "
            "with storage of its own; pass a plain torch.Tensor"
        )
    return out


def ready_layout(value: torch.Tensor, dtype: torch.dtype) -> bool:
    """Whether tensor ``value`` (of any class) has ``dtype``, lies contiguous on the CPU
    without a negation bit, and has storage where it has elements."""
    if not (value.dtype is dtype and value.is_cpu and value.is_contiguous() and not value.is_neg()):
        return False
    try:
        return value.numel() == 0 or value.data_ptr() != 0
    except RuntimeError:  # (a tensor without storage may refuse to give a pointer)
        return False
