"""The one input checker of :mod:`coagents.comdp`: tensors, distributions, MDPs, discounts.

Every public function of the package that takes a probability table (an MDP's
``P``, ``d0`` or ``reward_probs``, an agent policy ``pi[S, U, A]``, a coagent
mapping ``f[S, U]``, a plain policy ``[..., S, A]``, ``phi[U, A]``) passes it
through :func:`as_distributions`, and every function that takes an MDP or a
discount uses :func:`check_mdp` / :func:`check_gamma`. So they all reject the
same things with the same kind of message, naming the argument and the first
offending row, e.g. ``policy[2, :] (s=2) sums to 0.9; it must sum to 1 (within
1e-09)``.

Tolerance. A row must sum to 1 within ``max(tol, n * eps(dtype))``, where ``n``
is the row length and ``eps`` the machine epsilon of the dtype the values *came
in* (before conversion to float64). The second term is the rounding of
normalising ``n`` numbers in that dtype (at most about ``n * eps / 2``), so rows
normalised in float32 (``softmax`` on a float32 network output, say) are
accepted under the default ``tol = 1e-9``; float64 and integer inputs are held
to ``tol``.

Renormalisation. An accepted table is returned divided by its row sums (in
float64). Its values change by at most that tolerance, every table derived from
it (``M^A``, ``M^C``, a combined policy) is then stochastic to float64 rounding,
and tolerances never add up along a chain of constructions. For autograd this
means every function of a distribution here is a function of ``p / p.sum(-1)``:
its derivative along any direction inside the simplex is the derivative of the
paper's quantity, and its component along ``p`` itself is 0.
"""

from __future__ import annotations

import torch
from torch import Tensor

DTYPE = torch.float64
PROB_TOL = 1e-9
"""Default tolerance for "sums to 1" checks."""


def _index(mask: Tensor) -> tuple[int, ...]:
    """The first index (as a tuple) where ``mask`` is true."""
    return tuple(int(i) for i in torch.nonzero(mask)[0])


def _fmt(index: tuple[int, ...], trailing_colon: bool = False) -> str:
    inner = ", ".join(str(i) for i in index)
    if trailing_colon:
        inner = f"{inner}, :" if inner else ":"
    return f"[{inner}]"


def _label(index: tuple[int, ...], axes: tuple[str, ...] | None) -> str:
    """`` (s=2, u=1)`` for a row index, naming the trailing axes; empty without names."""
    if not axes or not index:
        return ""
    named = list(zip(axes[-len(index) :], index, strict=False))
    parts = [f"{axis}={i}" for axis, i in named if axis != "..."]
    return f" ({', '.join(parts)})" if parts else ""


def as_tensor(name: str, value: object) -> Tensor:
    """``value`` as a tensor of its own dtype (a tensor as is); a clear error if impossible.

    Python floats (lists, nested lists, scalars) are float64: ``torch.as_tensor``
    would make them torch's default float32, rounding every value to float32 and
    giving the row checks float32's rounding floor. Arrays keep their dtype.
    """
    if isinstance(value, Tensor):
        return value
    try:
        tensor = torch.as_tensor(value)
        if tensor.is_floating_point() and getattr(value, "dtype", None) is None:
            tensor = torch.as_tensor(value, dtype=DTYPE)  # Python floats are doubles
        return tensor
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} must be convertible to a tensor: {err}") from err


def as_float64(name: str, value: object) -> Tensor:
    """``value`` as a float64 tensor (autograd history is kept); clear error if impossible."""
    tensor = as_tensor(name, value)
    if tensor.dtype == torch.bool or tensor.is_complex():
        raise ValueError(f"{name} must hold real numbers, got dtype {tensor.dtype}")
    return tensor.to(DTYPE)


def check_shape(name: str, tensor: Tensor, expected: tuple[int, ...], dims: str) -> None:
    """Raise ``ValueError`` unless ``tensor.shape == expected`` (``dims`` names the axes)."""
    if tuple(tensor.shape) != tuple(expected):
        raise ValueError(
            f"{name} must have shape {dims} = {list(expected)}, got {list(tensor.shape)}"
        )


def check_shape_pattern(
    name: str, tensor: Tensor, shape: tuple[int | None, ...], dims: str, *, batch: bool = False
) -> list[str]:
    """Raise ``ValueError`` unless ``tensor`` has ``shape`` (``None``: any size).

    ``dims`` names the axes (``"[S, U, A]"``); ``batch`` allows leading axes. The
    message shows the expected sizes with unchecked axes by name, e.g. ``pi must
    have shape [S, U, A] = [4, U, 2], got [4, 3, 3]``. Returns the axis names.
    """
    names = [d.strip() for d in dims.strip("[]").split(",")]
    if len(names) != len(shape):
        raise AssertionError(f"dims {dims} does not match shape {shape}")  # a bug here, not input
    got = tuple(tensor.shape)
    n_lead = len(got) - len(shape)
    ok = n_lead == 0 or (batch and n_lead > 0)
    ok = ok and all(e is None or e == g for e, g in zip(shape, got[n_lead:], strict=True))
    if not ok:
        expected = ", ".join(n if e is None else str(e) for n, e in zip(names, shape, strict=True))
        lead = "..., " if batch else ""
        raise ValueError(
            f"{name} must have shape [{lead}{', '.join(names)}] = [{lead}{expected}], "
            f"got {list(got)}"
        )
    return names


def check_finite(name: str, tensor: Tensor) -> None:
    """Raise ``ValueError`` naming the first NaN or infinite entry of ``tensor``."""
    bad = ~torch.isfinite(tensor.detach())
    if bad.any():
        idx = _index(bad)
        raise ValueError(f"{name}{_fmt(idx)} = {tensor[idx].item()} is not finite")


def rounding_tol(dtype: torch.dtype, n: int) -> float:
    """How far from 1 a sum of ``n`` probabilities normalised in ``dtype`` can be: ``n * eps``.

    0 for integer dtypes (their values are exact).
    """
    if not dtype.is_floating_point:
        return 0.0
    return n * torch.finfo(dtype).eps


def check_distributions(
    name: str,
    tensor: Tensor,
    tol: float = PROB_TOL,
    *,
    source_dtype: torch.dtype = DTYPE,
    axes: tuple[str, ...] | None = None,
    hint: str = "",
) -> None:
    """Raise ``ValueError`` unless every slice ``tensor[..., :]`` is a probability distribution.

    Rows must be finite, non-negative and sum to 1 within
    ``max(tol, rounding_tol(source_dtype, row length))``. The message names the
    array and the offending index, e.g. ``P[2, 1, :] sums to 0.9 ...`` or
    ``P[0, 1, 3] = -0.1 is negative``; ``axes`` (the names of all axes, e.g.
    ``("s", "u", "a")``) adds `` (s=2, u=1)``; ``hint`` is appended to the
    message for rows that sum to 0.
    """
    check_finite(name, tensor)
    t = tensor.detach()
    negative = t < 0
    if negative.any():
        idx = _index(negative)
        raise ValueError(
            f"{name}{_fmt(idx)}{_label(idx, axes)} = {t[idx].item():.6g} "
            "is negative; probabilities must be >= 0"
        )
    allowed = max(float(tol), rounding_tol(source_dtype, t.shape[-1] if t.dim() else 1))
    sums = t.sum(dim=-1)
    off = (sums - 1).abs() > allowed
    if off.any():
        idx = _index(off) if sums.dim() > 0 else ()
        total = sums[idx].item()
        extra = f"; {hint}" if hint and total == 0 else ""
        raise ValueError(
            f"{name}{_fmt(idx, trailing_colon=True)}{_label(idx, axes and axes[:-1])} sums to "
            f"{total:.12g}; it must sum to 1 (within {allowed:g}){extra}"
        )


def as_distributions(
    name: str,
    value: object,
    shape: tuple[int | None, ...],
    dims: str,
    *,
    tol: float = PROB_TOL,
    batch: bool = False,
    hint: str = "",
) -> Tensor:
    """The shared checker: ``value`` as a float64 table of distributions over its last axis.

    Args:
        name: the argument's name, used in every message.
        value: a tensor, array or nested list.
        shape: the expected shape; ``None`` entries accept any size (e.g. ``U``).
        dims: the axes' names as written in messages, e.g. ``"[S, U, A]"``.
        tol: the "sums to 1" tolerance (see the module docstring for the
            dtype-dependent floor).
        batch: allow leading batch axes before ``shape`` (``[..., S, A]``).
        hint: appended to the message for a row of zeros.

    Returns the table divided by its row sums (float64, autograd history kept).
    Raises ``ValueError`` on a wrong shape, a non-finite or negative entry, or a
    row whose sum is off.
    """
    tensor = as_tensor(name, value)
    source_dtype = tensor.dtype
    tensor = as_float64(name, tensor)
    names = check_shape_pattern(name, tensor, shape, dims, batch=batch)
    if 0 in tensor.shape[tensor.dim() - len(shape) :]:
        raise ValueError(f"{name} must have every size in {dims} >= 1, got {list(tensor.shape)}")
    n_lead = tensor.dim() - len(shape)
    axes: list[str] = []
    for n in names:  # [S, A, S] -> s, a, s' (a repeated axis is primed)
        axis = n.lower()
        axes.append(axis + "'" if axis in axes else axis)
    axes = ("...",) * n_lead + tuple(axes)
    check_distributions(name, tensor, tol, source_dtype=source_dtype, axes=axes, hint=hint)
    return tensor / tensor.sum(dim=-1, keepdim=True)


def check_int(name: str, value: object, minimum: int) -> int:
    """``value`` as an ``int`` >= ``minimum`` (bools and non-integral numbers are rejected)."""
    if isinstance(value, bool) or not isinstance(value, int | float | Tensor):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        as_int = int(value)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from err
    if as_int != value or as_int < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return as_int


def check_gamma(gamma: object) -> float:
    """``gamma`` as a float in ``[0, 1)``; ``ValueError`` otherwise.

    ``gamma = 1`` is not supported: ``I - P_pi`` is singular for every policy
    (its rows sum to 0), so the linear solves raise or silently return huge
    values, and the discounted state distribution sums to ``1 / (1 - gamma)``.
    """
    if isinstance(gamma, (bool, str, bytes)):  # (float() reads "0.9" and False)
        raise ValueError(f"gamma must be a number in [0, 1), got {gamma!r}")
    try:
        value = float(gamma)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"gamma must be a number in [0, 1), got {gamma!r}") from err
    if not 0.0 <= value < 1.0:  # also rejects NaN
        extra = (
            " (gamma = 1 is not supported: I - gamma P_pi is singular and "
            "1 / (1 - gamma) is infinite)"
            if value == 1.0
            else ""
        )
        raise ValueError(f"gamma must be in [0, 1), got {value}{extra}")
    return value
