"""Fixed input bases: identity, Fourier (coupled and uncoupled) and polynomial.

Following Konidaris, Osentoski & Thomas (2011), every input is first scaled to
``[0, 1]`` by its known bounds; inputs outside the bounds are clipped to them
(``out_of_bounds="clip"``, the default) or rejected with a ``ValueError``
(``out_of_bounds="raise"``, which costs a host synchronisation per call).

- Fourier, coupled, order ``n``: ``cos(pi c . x)`` for every ``c`` in
  ``{0..n}^d`` (``(n+1)^d`` terms, in ``itertools.product`` order).
- Fourier, uncoupled, order ``n``: the constant 1 and ``cos(pi k x_j)`` for
  ``j = 1..d``, ``k = 1..n`` (``d n + 1`` terms).
- Polynomial, uncoupled, order ``n``: the constant 1 and ``x_j^k`` for
  ``j = 1..d``, ``k = 1..n`` (``d n + 1`` terms).
- Identity: the scaled inputs themselves (``d`` terms), optionally with a
  constant 1 first.

The Fourier step-size rule ``alpha_i = alpha / ||c_i||`` (``alpha`` for
``c = 0``) is available as :meth:`Basis.step_size_scale`.

All functions map ``x`` ``[..., d]`` to ``[..., m]``.
"""

from __future__ import annotations

import itertools
import math

import torch

KINDS = ("identity", "fourier", "polynomial")
#: refuse bases larger than this (a coupled basis grows as (n+1)^d)
MAX_TERMS = 100_000


def scale_to_unit(
    x: torch.Tensor, low: torch.Tensor, high: torch.Tensor, out_of_bounds: str = "clip"
) -> torch.Tensor:
    """Scale ``x`` ``[..., d]`` from ``[low, high]`` (each ``[d]``) to ``[0, 1]``."""
    unit = (x - low) / (high - low)
    if out_of_bounds == "raise":
        bad = (unit < 0) | (unit > 1)
        if bool(bad.any()):
            index = tuple(int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"basis input {x[index].item():.6g} at index {index} lies outside its declared "
                f"bounds [{low[index[-1]].item():.6g}, {high[index[-1]].item():.6g}]"
            )
        return unit
    return unit.clamp(0.0, 1.0)


def fourier_coefficients(d: int, order: int, coupled: bool) -> torch.Tensor:
    """The frequency vectors ``c_i`` ``[m, d]`` of a Fourier basis."""
    if coupled:
        rows = list(itertools.product(range(order + 1), repeat=d))
    else:
        rows = [(0,) * d]
        for j in range(d):
            for k in range(1, order + 1):
                row = [0] * d
                row[j] = k
                rows.append(tuple(row))
    return torch.tensor(rows, dtype=torch.float64)


def n_terms(kind: str, d: int, order: int, coupled: bool = False, constant: bool = True) -> int:
    """How many features a basis produces for ``d`` inputs."""
    if kind == "identity":
        return d + int(constant)
    if kind == "fourier" and coupled:
        return (order + 1) ** d
    return d * order + 1


class Basis:
    """A fixed basis over ``d`` bounded inputs.

    Args:
        kind: ``"identity"``, ``"fourier"`` or ``"polynomial"``.
        low, high: the inputs' bounds, each ``[d]`` (finite).
        order: the order ``n`` (Fourier / polynomial).
        coupled: full Fourier basis ``{0..n}^d`` instead of the uncoupled one
            (polynomial bases are uncoupled only).
        constant: for the identity basis, prepend the constant 1.
        out_of_bounds: ``"clip"`` or ``"raise"``.
    """

    def __init__(
        self,
        kind: str,
        low,
        high,
        *,
        order: int = 1,
        coupled: bool = False,
        constant: bool = False,
        out_of_bounds: str = "clip",
    ) -> None:
        if kind not in KINDS:
            raise ValueError(f"basis kind must be one of {list(KINDS)}, got {kind!r}")
        if out_of_bounds not in ("clip", "raise"):
            raise ValueError(f"out_of_bounds must be 'clip' or 'raise', got {out_of_bounds!r}")
        if isinstance(order, bool) or not isinstance(order, int) or order < 0:
            raise ValueError(f"basis order must be an int >= 0, got {order!r}")
        if kind == "polynomial" and coupled:
            raise ValueError("only the uncoupled polynomial basis is implemented")
        low = torch.as_tensor(low, dtype=torch.float64).flatten()
        high = torch.as_tensor(high, dtype=torch.float64).flatten()
        if low.shape != high.shape:
            raise ValueError(f"basis bounds differ in shape: low {low.shape}, high {high.shape}")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError(
                "basis bounds must be finite; give low/high explicitly for unbounded inputs"
            )
        if not (high > low).all():
            raise ValueError("basis bounds need high > low for every input")
        terms = n_terms(kind, low.numel(), order, bool(coupled), bool(constant))
        if terms > MAX_TERMS:
            raise ValueError(
                f"a {'coupled ' if coupled else ''}{kind} basis of order {order} over "
                f"{low.numel()} inputs has {terms} terms (limit {MAX_TERMS}); use the uncoupled "
                "basis or a lower order"
            )
        self.kind, self.order, self.coupled = kind, order, bool(coupled)
        self.constant, self.out_of_bounds = bool(constant), out_of_bounds
        self.low, self.high = low, high
        self.span = high - low
        self.d = low.numel()
        self.coefficients = (
            fourier_coefficients(self.d, order, self.coupled) if kind == "fourier" else None
        )
        self.n_features = n_terms(kind, self.d, order, self.coupled, self.constant)

    def to(self, device, dtype) -> Basis:
        self.low = self.low.to(device, dtype)
        self.high = self.high.to(device, dtype)
        self.span = self.high - self.low
        if self.coefficients is not None:
            self.coefficients = self.coefficients.to(device, dtype)
        return self

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Features ``[..., m]`` of inputs ``x`` ``[..., d]``."""
        if self.out_of_bounds == "clip":  # scale_to_unit, with the span computed once
            unit = ((x - self.low) / self.span).clamp_(0.0, 1.0)
        else:
            unit = scale_to_unit(x, self.low, self.high, self.out_of_bounds)
        if self.kind == "identity":
            if not self.constant:
                return unit
            return torch.cat((torch.ones_like(unit[..., :1]), unit), -1)
        if self.kind == "fourier":
            return torch.cos(math.pi * (unit @ self.coefficients.T))
        powers = unit.unsqueeze(-1) ** torch.arange(
            1, self.order + 1, device=x.device, dtype=x.dtype
        )
        return torch.cat((torch.ones_like(unit[..., :1]), powers.flatten(-2)), -1)

    def step_size_scale(self) -> torch.Tensor:
        """Per-feature step-size multipliers ``[m]``: ``1 / ||c_i||`` for Fourier (1 for c=0)."""
        if self.coefficients is None:
            return torch.ones(self.n_features, dtype=self.low.dtype, device=self.low.device)
        norms = self.coefficients.norm(dim=-1)
        return torch.where(norms > 0, 1.0 / norms.clamp_min(1e-12), torch.ones_like(norms))
