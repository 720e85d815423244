"""Per-unit hyperparameters: fixed values or draws from a distribution.

The paper selects the learning parameters of its 1000 feature coagents "randomly
from a distribution of reasonable parameters". A population therefore accepts,
for each hyperparameter, either a number (every unit gets it) or a distribution
from which each unit of each replica draws its own value once, at build time.
The draws are stored as buffers in the population's ``state_dict``, so a resumed
run keeps them.

Accepted forms (the same in Python and in Hydra YAML):

- a number: ``alpha: 0.1``;
- a distribution object: ``LogUniform(1e-3, 1e-1)``, or in YAML
  ``{_target_: coagents.hyper.LogUniform, low: 1e-3, high: 1e-1}``;
- a plain mapping with a ``dist`` key: ``{dist: loguniform, low: 1e-3, high: 1e-1}``,
  ``{dist: uniform, low: 0, high: 1}``, ``{dist: choice, values: [0.5, 0.9]}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch


class Distribution:
    """A distribution of per-unit hyperparameter values."""

    def sample(self, shape: tuple[int, ...], generator: torch.Generator | None) -> torch.Tensor:
        """Draw a float64 tensor of ``shape`` on the CPU."""
        raise NotImplementedError

    def bounds(self) -> tuple[float, float]:
        """The smallest and largest value a draw can take (for range checks)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Fixed(Distribution):
    value: float

    def sample(self, shape, generator):
        return torch.full(shape, float(self.value), dtype=torch.float64)

    def bounds(self):
        return float(self.value), float(self.value)


@dataclass(frozen=True)
class Uniform(Distribution):
    low: float
    high: float

    def __post_init__(self):
        if not self.low <= self.high:
            raise ValueError(f"Uniform needs low <= high, got low={self.low}, high={self.high}")

    def sample(self, shape, generator):
        u = torch.rand(shape, generator=generator, dtype=torch.float64)
        return self.low + (self.high - self.low) * u

    def bounds(self):
        return float(self.low), float(self.high)


@dataclass(frozen=True)
class LogUniform(Distribution):
    low: float
    high: float

    def __post_init__(self):
        if not 0 < self.low <= self.high:
            raise ValueError(
                f"LogUniform needs 0 < low <= high, got low={self.low}, high={self.high}"
            )

    def sample(self, shape, generator):
        u = torch.rand(shape, generator=generator, dtype=torch.float64)
        log_low, log_high = math.log(self.low), math.log(self.high)
        return torch.exp(log_low + (log_high - log_low) * u)

    def bounds(self):
        return float(self.low), float(self.high)


@dataclass(frozen=True)
class Choice(Distribution):
    values: tuple[float, ...]

    def __init__(self, values: Sequence[float]):
        values = tuple(float(v) for v in values)
        if not values:
            raise ValueError("Choice needs at least one value")
        object.__setattr__(self, "values", values)

    def sample(self, shape, generator):
        index = torch.randint(len(self.values), shape, generator=generator)
        return torch.tensor(self.values, dtype=torch.float64)[index]

    def bounds(self):
        return min(self.values), max(self.values)


_BY_NAME = {"fixed": Fixed, "uniform": Uniform, "loguniform": LogUniform, "choice": Choice}


def as_distribution(spec, name: str = "hyperparameter") -> Distribution:
    """Turn a number, a :class:`Distribution` or a ``{dist: ...}`` mapping into a Distribution.

    Raises:
        TypeError / ValueError naming ``name`` when ``spec`` is none of these.
    """
    if isinstance(spec, Distribution):
        return spec
    if isinstance(spec, bool):
        raise TypeError(f"{name}: expected a number or a distribution, got a bool ({spec})")
    if isinstance(spec, int | float):
        return Fixed(float(spec))
    if isinstance(spec, Mapping):
        spec = dict(spec)
        kind = spec.pop("dist", None)
        if kind not in _BY_NAME:
            raise ValueError(
                f"{name}: a distribution mapping needs 'dist' in {sorted(_BY_NAME)}, got {kind!r}"
            )
        try:
            return _BY_NAME[kind](**spec)
        except TypeError as error:
            raise ValueError(f"{name}: bad arguments for dist={kind}: {error}") from None
    raise TypeError(
        f"{name}: expected a number, a coagents.hyper.Distribution or a {{dist: ...}} mapping, "
        f"got {type(spec).__name__}"
    )


def sample_hyper(
    spec,
    shape: tuple[int, ...],
    generator: torch.Generator | None,
    *,
    name: str,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Draw one value per entry of ``shape`` (e.g. ``(batch, n_units)``) and check its range.

    The range is checked on the distribution's bounds before drawing, so a bad
    config fails at build time with the hyperparameter's name in the message.
    ``generator`` must be a CPU generator (draws happen once, at build time, on
    the CPU, and are then moved to ``device``).
    """
    dist = as_distribution(spec, name)
    lo, hi = dist.bounds()
    values = dist.values if isinstance(dist, Choice) else (lo, hi)  # (min/max skip a NaN)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name}: values must be finite numbers, but {dist} gives {lo}..{hi}")
    too_low = low is not None and (lo < low if low_inclusive else lo <= low)
    too_high = high is not None and (hi > high if high_inclusive else hi >= high)
    if too_low or too_high:
        left = "[" if low_inclusive else "("
        right = "]" if high_inclusive else ")"
        raise ValueError(
            f"{name}: values must lie in {left}{low if low is not None else '-inf'}, "
            f"{high if high is not None else 'inf'}{right}, but {dist} ranges over [{lo}, {hi}]"
        )
    values = dist.sample(shape, generator)
    return values.to(dtype=dtype, device=device)
