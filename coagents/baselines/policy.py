"""What the K&S and NAC baselines share: space checks, the basis, the Bernoulli-logistic policy.

The policy of both baselines is the one the paper's comparison implies (its
NAC system is 50 actuators x (20 LIDAR readings + bias) compatible features):
every binary actuator ``j`` is a Bernoulli-logistic unit over fixed features
``phi(s)`` of the observation,

    p_j(s) = sigmoid(theta_j . phi(s)),    a_j ~ Bernoulli(p_j),

with ``theta`` ``[B, U, m]`` for ``B`` replicas, ``U`` units (actuators) and
``m`` features; ``grad_theta_j log pi(a | s) = (a_j - p_j) phi(s)``. The
features come from :class:`coagents.bases.Basis` with the observation
space's bounds (or explicit ``obs_low``/``obs_high``): the identity basis
*with a bias* (``d + 1`` features), or the uncoupled Fourier or polynomial
basis of order ``n`` (``d n + 1`` features, the constant included).

Action spaces: ``MultiBinary(n)`` (``n`` units, actions ``[B, n]``) and
``Discrete(2)`` (one unit, actions ``[B, 1]``, value 1 with probability
``p``). Actions are ``torch.long`` 0/1.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces

from coagents.bases import KINDS, Basis

__all__ = ["BernoulliLogisticPolicy", "check_spaces", "make_basis", "parse_basis"]


def parse_basis(basis: str, order: int) -> tuple[str, int]:
    """``("fourier:3", _) -> ("fourier", 3)``; ``("fourier", 2) -> ("fourier", 2)``.

    The ``kind:order`` form lets one sweep axis list the paper's bases without
    repeating the identity basis once per order.
    """
    if not isinstance(basis, str):
        raise ValueError(f"basis must be a string such as 'identity' or 'fourier:2', got {basis!r}")
    kind, sep, suffix = basis.partition(":")
    if sep:
        try:
            order = int(suffix)
        except ValueError:
            raise ValueError(f"basis {basis!r}: the order after ':' must be an integer") from None
    if kind not in KINDS:
        raise ValueError(
            f"basis kind must be one of {list(KINDS)} (e.g. 'fourier:2'), got {basis!r}"
        )
    if isinstance(order, bool) or not isinstance(order, int) or order < 0:
        raise ValueError(f"basis order must be an int >= 0, got {order!r}")
    return kind, order


def check_spaces(observation_space, action_space, who: str) -> tuple[int, int, bool]:
    """``(obs_dim, n_units, discrete)`` for a Box observation and a binary action space."""
    if not isinstance(observation_space, spaces.Box):
        raise TypeError(
            f"{who} needs a Box observation space (bounded reals), got {observation_space}"
        )
    obs_dim = int(np.prod(observation_space.shape))
    if obs_dim < 1:
        raise ValueError(f"{who}: the observation space {observation_space} is empty")
    if isinstance(action_space, spaces.MultiBinary):
        shape = tuple(int(d) for d in np.atleast_1d(action_space.n))
        if len(shape) != 1 or shape[0] < 1:
            raise ValueError(f"{who} supports 1-D MultiBinary(n) actions, got {action_space}")
        return obs_dim, shape[0], False
    if isinstance(action_space, spaces.Discrete):
        if int(action_space.n) != 2 or int(action_space.start) != 0:
            raise ValueError(
                f"{who} supports Discrete(2) (one Bernoulli unit) and MultiBinary(n) actions, "
                f"got {action_space}"
            )
        return obs_dim, 1, True
    raise TypeError(
        f"{who} supports MultiBinary(n) and Discrete(2) action spaces, got {action_space}"
    )


def make_basis(
    kind: str,
    order: int,
    observation_space: spaces.Box,
    obs_low=None,
    obs_high=None,
    out_of_bounds: str = "clip",
) -> Basis:
    """The basis over the flattened observation, bounded by the space or by ``obs_low/high``."""
    d = int(np.prod(observation_space.shape))
    if (obs_low is None) != (obs_high is None):
        raise ValueError("obs_low and obs_high must be given together")
    if obs_low is None:
        low = np.asarray(observation_space.low, dtype=np.float64).flatten()
        high = np.asarray(observation_space.high, dtype=np.float64).flatten()
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(
                f"the observation space {observation_space} is unbounded; give obs_low and "
                "obs_high (the bounds the basis scales by; values outside are clipped)"
            )
    else:
        bounds = []
        for name, value in (("obs_low", obs_low), ("obs_high", obs_high)):
            value = np.asarray(value, dtype=np.float64).flatten()
            if value.size not in (1, d):
                raise ValueError(
                    f"{name} must be one number or {d} (one per observation entry of "
                    f"{observation_space}), got {value.size}"
                )
            bounds.append(np.broadcast_to(value, (d,)).copy())
        low, high = bounds
    return Basis(
        kind,
        low,
        high,
        order=order,
        coupled=False,
        constant=kind == "identity",
        out_of_bounds=out_of_bounds,
    )


class BernoulliLogisticPolicy(torch.nn.Module):
    """``U`` Bernoulli-logistic units over basis features, for ``B`` replicas.

    The parameters are the buffer ``weight`` ``[B, U, m]`` (no autograd; the
    learners change it in place), initially 0: every unit starts at ``p = 1/2``,
    the uniformly random policy.
    """

    def __init__(
        self, basis: Basis, n_units: int, batch_size: int, device, dtype: torch.dtype
    ) -> None:
        super().__init__()
        self.basis = basis.to(device, dtype)
        self.n_units, self.n_features = n_units, basis.n_features
        self.batch_size, self.dtype = batch_size, dtype
        self.register_buffer(
            "weight", torch.zeros(batch_size, n_units, basis.n_features, device=device, dtype=dtype)
        )

    @property
    def n_parameters(self) -> int:
        """Parameters per replica, ``U m``."""
        return self.n_units * self.n_features

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """``phi(s)`` ``[B, m]`` of observations ``[B, ...]``."""
        if obs.shape[0] != self.batch_size:
            raise ValueError(
                f"expected observations for {self.batch_size} replicas, got shape "
                f"{tuple(obs.shape)}"
            )
        return self.basis(obs.reshape(self.batch_size, -1).to(self.dtype))

    def probabilities(self, phi: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        """``p`` ``[B, U]`` for features ``phi`` ``[B, m]`` (default weights: ``self.weight``)."""
        weight = self.weight if weight is None else weight
        return torch.sigmoid(torch.bmm(weight, phi.unsqueeze(-1)).squeeze(-1))

    @staticmethod
    def sample(p: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """0/1 ``long`` actions: ``a = 1`` where the uniform draw ``noise < p``."""
        return (noise < p).long()

    @staticmethod
    def score(action: torch.Tensor, p: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """``grad_theta log pi(a | s)`` ``[B, U, m]``: ``(a_j - p_j) phi(s)`` for every unit."""
        return (action.to(p.dtype) - p).unsqueeze(-1) * phi.unsqueeze(-2)

    def extra_repr(self) -> str:
        b = self.basis
        return (
            f"units={self.n_units}, basis={b.kind}, order={b.order}, features={self.n_features}, "
            f"replicas={self.batch_size}"
        )
