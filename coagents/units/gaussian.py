"""Gaussian actor units: continuous actions from a TD error broadcast by a critic.

Each unit ``i`` of replica ``b`` outputs one real action, drawn from
``N(mu, sigma^2)`` with a state-dependent mean ``mu = theta . x`` over the
population's shared input ``x`` (the node's inputs plus a bias) and a
standard deviation ``sigma = exp(s)`` that does not depend on the state: one
``s`` per unit (per action dimension), learned or fixed. The actor half of
actor-critic with eligibility traces (Sutton & Barto 2018, 13.5 and 13.7;
Degris, Pilarski & Sutton 2012), for the transition whose first action ``a``
was sampled at ``x`` with ``mu``, ``sigma``::

    score_mu = (a - mu) x                   (scale_mean_score=True, the default)
             = (a - mu) / sigma^2 x         (scale_mean_score=False: grad_theta log pi)
    score_s  = (a - mu)^2 / sigma^2 - 1     (grad_s log pi)
    z_theta = gamma lambda z_theta + score_mu;   z_s = gamma lambda z_s + score_s
        (only if the unit's output was used downstream)
    theta += alpha [/ |x|^2] delta z_theta;   s += alpha_sigma delta z_s   (if learn_sigma)
    s is kept in [log sigma_min, log sigma_max]
    z = 0 if terminated or truncated (the critic bootstraps; the actor only clears)

Choices where the sources leave room:

- **The mean's score is scaled by sigma^2** by default. The plain score
  ``(a - mu) / sigma^2 x`` has a magnitude of order ``1 / sigma`` (``a - mu``
  is of order ``sigma``), so a learned ``sigma`` that shrinks makes the mean's
  steps grow without bound and a fixed ``alpha`` that suits a wide policy
  diverges on a narrow one. Multiplying by ``sigma^2``, the inverse Fisher
  information of ``mu``, is the natural gradient for the mean: the same
  direction, with steps of the scale of the actions whatever ``sigma`` is
  (Degris et al. 2012 use it; Sutton & Barto 2018, 13.7, mention it). The log
  std keeps its plain score (its Fisher information is the constant 2).
- **Bounds.** With ``low``/``high`` the *executed* action (the output) is
  ``clip(a, low, high)``, but the score is taken at the sampled ``a``: the
  policy that is improved is the Gaussian that was sampled; clipping is part
  of the environment's response to it. Without bounds (or with bounds wider
  than a ``Box`` action space's) the env still gets ``clip(a)`` to the space's
  bounds, and the network warns at setup (:mod:`coagents.spaces`: the rule);
  what the actor learns is the same, its output alone (what other nodes read)
  is not clipped.
- **Draws.** One uniform draw ``u`` per unit and step gives
  ``a = mu + sigma Phi^-1(u)`` (the inverse normal CDF), ``u`` kept inside
  ``[2^-25, 1 - 2^-24]``: samples within about 5.4 standard deviations.
- **Greedy mode** (``eval()``): the mean, clipped to the bounds; no draws.

A caveat of clipping: a mean far outside the bounds executes the bound
whatever is drawn, so the rewards no longer depend on the draw and the rule
gets no signal to bring the mean back; keep the step sizes modest (or
``normalize_step``) so that the mean does not overshoot early on.

There is no kernel: the unit runs the torch code (``kernel="auto"``
or ``"eager"``), on any device and dtype.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from coagents.node import BuildContext, OutputSpec
from coagents.units.base import Population

#: the range of the uniform draws turned into normal deviates (finite quantiles)
U_LOW, U_HIGH = 2.0**-25, 1.0 - 2.0**-24


def _bound(value, shape: tuple[int, ...], name: str, ctx: BuildContext) -> torch.Tensor | None:
    """A bound as a float64 tensor of the unit shape (``None`` if not given)."""
    if value is None:
        return None
    bound = torch.as_tensor(value, dtype=torch.float64).flatten()
    n = math.prod(shape)
    if bound.numel() not in (1, n):
        raise ValueError(
            f"node '{ctx.name}' (GaussianActor): {name} must be a number or {n} values, "
            f"got {bound.numel()}"
        )
    if bool(bound.isnan().any()):  # (an infinite entry: that dimension unbounded on that side)
        raise ValueError(f"node '{ctx.name}' (GaussianActor): {name} must not be NaN")
    return bound.expand(n).clone()


class GaussianActor(Population):
    """Gaussian actor units with a linear mean and a per-unit (log) standard deviation.

    Args:
        n_units: number of units, or a unit shape (e.g. a ``Box`` action
            space's shape); output ``[B, *unit_shape]`` float.
        alpha: step size of the mean's weights (per unit; number or distribution).
        alpha_sigma: step size of the log standard deviation.
        gamma, lam: discount and trace decay (per unit).
        sigma: the initial standard deviation (per unit; number or distribution).
        learn_sigma: learn the standard deviation (``False``: it stays ``sigma``).
        sigma_min, sigma_max: the range the learned standard deviation is kept in.
        low, high: action bounds (a number or one per unit, ``-inf``/``inf`` where a
            unit is unbounded on that side; ``None``: unbounded).
        scale_mean_score: multiply the mean's score by ``sigma^2`` (see the
            module docs; default ``True``).
        normalize_step: divide ``alpha`` (the mean's step size) by ``||x||^2``
            of the input (normalised LMS: the step on ``mu`` itself is then
            ``alpha delta (a - mu)`` whatever the number and scale of the
            inputs); the log std's step is not divided.
        state_independent: ignore the inputs (the mean is the bias alone).
        bias, in_features, init_std, kernel: see
            :class:`~coagents.units.base.Population` (no kernel).

    Tensors (``D`` = input length with bias): ``weight`` and ``trace``
    ``[B, n, D]``; ``log_sigma`` and ``trace_sigma`` ``[B, n]``; per-unit
    hyperparameters ``[B, n]``; caches ``x_prev``/``x_cur`` ``[B, D]``, and
    ``a_prev``/``a_cur`` (the sampled, unclipped actions), ``mu_prev``/``mu_cur``
    and ``sigma_prev``/``sigma_cur`` ``[B, n]``.
    """

    stochastic = True
    needs_td_error = True

    def __init__(
        self,
        n_units: int | Sequence[int] = 1,
        *,
        alpha=0.01,
        alpha_sigma=0.001,
        gamma=0.99,
        lam=0.9,
        sigma=1.0,
        learn_sigma: bool = True,
        sigma_min: float = 1e-3,
        sigma_max: float | None = None,
        low=None,
        high=None,
        scale_mean_score: bool = True,
        normalize_step: bool = False,
        state_independent: bool = False,
        bias: bool = True,
        in_features: int | None = None,
        init_std: float = 0.0,
        kernel: str = "auto",
    ) -> None:
        super().__init__(
            n_units,
            bias=bias or state_independent,
            in_features=in_features,
            init_std=init_std,
            kernel=kernel,
        )
        if not 0 < float(sigma_min) < math.inf:
            raise ValueError(f"GaussianActor: sigma_min must be > 0, got {sigma_min!r}")
        if sigma_max is not None and not float(sigma_max) > float(sigma_min):
            raise ValueError(
                f"GaussianActor: sigma_max must be > sigma_min={sigma_min}, got {sigma_max!r}"
            )
        self.sigma_min = float(sigma_min)
        self.sigma_max = None if sigma_max is None else float(sigma_max)
        self.learn_sigma = bool(learn_sigma)
        self.scale_mean_score = bool(scale_mean_score)
        self.normalize_step = bool(normalize_step)
        self.state_independent = bool(state_independent)
        self.bounds = (low, high)
        self._specs = dict(alpha=alpha, alpha_sigma=alpha_sigma, gamma=gamma, lam=lam, sigma=sigma)

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._build_inputs(inputs, ctx, used=not self.state_independent)
        if self.state_independent and self.declared_in_features not in (None, 0):
            raise ValueError(f"node '{ctx.name}': a state_independent actor reads no inputs")
        B, n, D = ctx.batch_size, self.n_units, self.input_dim
        s = self._specs
        self._hyper(s["alpha"], ctx, "alpha", low=0.0)
        self._hyper(s["alpha_sigma"], ctx, "alpha_sigma", low=0.0)
        self._hyper(s["gamma"], ctx, "gamma", low=0.0, high=1.0)
        self._hyper(s["lam"], ctx, "lam", low=0.0, high=1.0)
        high_sigma = math.inf if self.sigma_max is None else self.sigma_max
        sigma = self._hyper(s["sigma"], ctx, "sigma0", low=self.sigma_min, high=high_sigma)
        self.weight = self._init_weight((B, n, D), ctx)
        self.log_sigma = torch.nn.Parameter(sigma.log(), requires_grad=False)
        real = dict(device=ctx.device, dtype=ctx.dtype)
        self.register_buffer("trace", torch.zeros(B, n, D, **real))
        self.register_buffer("trace_sigma", torch.zeros(B, n, **real))
        for name in ("a", "mu", "sigma"):  # (sigma: finite scores even before two acts)
            start = sigma.clone() if name == "sigma" else torch.zeros(B, n, **real)
            self.register_buffer(f"{name}_prev", start)
            self.register_buffer(f"{name}_cur", start.clone())
        low = _bound(self.bounds[0], self.unit_shape, "low", ctx)
        high = _bound(self.bounds[1], self.unit_shape, "high", ctx)
        lowest = torch.tensor(-math.inf, dtype=torch.float64) if low is None else low
        highest = torch.tensor(math.inf, dtype=torch.float64) if high is None else high
        if not bool((lowest < highest).all()):  # (also a low of +inf, a high of -inf)
            raise ValueError(f"node '{ctx.name}' (GaussianActor): low must be below high")
        for name, bound in (("low", low), ("high", high)):
            value = None if bound is None else bound.to(ctx.device, ctx.dtype)
            self.register_buffer(f"action_{name}", value, persistent=False)
        if low is not None or high is not None:  # (the spec: both sides, -inf/inf if open)
            n = math.prod(self.unit_shape)
            low, high = lowest.expand(n).clone(), highest.expand(n).clone()
        self.output = OutputSpec(self.unit_shape, low=low, high=high)
        return self.output

    def noise_shape(self) -> tuple[int, ...]:
        """``[B, n]``: one uniform draw per unit, turned into ``Phi^-1(u)``."""
        return (self.batch_size, self.n_units)

    # -- acting -----------------------------------------------------------------------
    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """``mu`` ``[B, n]`` for input vectors ``x`` ``[B, D]`` (bias included)."""
        return torch.matmul(self.weight, x.unsqueeze(-1)).squeeze(-1)

    def _input_vector(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        return super()._input_vector(() if self.state_independent else inputs)

    def _clip(self, action: torch.Tensor) -> torch.Tensor:
        b = self._buffers
        low, high = b["action_low"], b["action_high"]
        if low is None and high is None:
            return action
        return torch.clamp(action, low, high)

    def _sample(self, x: torch.Tensor, noise: torch.Tensor | None):
        """``(mu, sigma, a)`` ``[B, n]``: a sample of each unit's Gaussian at inputs ``x``."""
        mu = self.mean(x)
        sigma = self._parameters["log_sigma"].exp()
        if noise is None:
            noise = torch.rand(mu.shape, device=mu.device, dtype=mu.dtype)
        z = torch.special.ndtri(noise.reshape(mu.shape).clamp(U_LOW, U_HIGH))
        return mu, sigma, mu + sigma * z

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        if not self.training:
            return self._act_greedy(inputs)
        x = self._read_inputs(() if self.state_independent else inputs)
        mu, sigma, action = self._sample(x, noise)
        b = self._buffers
        for name, value in (("a", action), ("mu", mu), ("sigma", sigma)):
            b[f"{name}_prev"], b[f"{name}_cur"] = b[f"{name}_cur"], value
        return self._clip(action).view(-1, *self.unit_shape)

    def act_final(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """A sample at the final inputs of a truncated episode; nothing is cached."""
        if not self.training:
            return self._act_greedy(inputs)
        action = self._sample(self._input_vector(inputs), noise)[2]
        return self._clip(action).view(-1, *self.unit_shape)

    def _act_greedy(self, inputs) -> torch.Tensor:
        """Greedy mode: the mean, clipped to the bounds."""
        mu = self.mean(self._input_vector(inputs))
        return self._clip(mu).view(-1, *self.unit_shape)

    # -- learning ---------------------------------------------------------------------
    def scores(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The scores of the cached transition: ``[B, n, D]`` (the mean's) and ``[B, n]`` (s)."""
        b = self._buffers
        sigma2 = b["sigma_prev"].square()
        centred = b["a_prev"] - b["mu_prev"]
        mean_factor = centred if self.scale_mean_score else centred / sigma2
        score_mu = mean_factor.unsqueeze(-1) * b["x_prev"].unsqueeze(1)
        return score_mu, centred.square() / sigma2 - 1.0

    def learn(
        self, reward, terminated, truncated=None, *, td_error=None, active=None, mask=None
    ) -> None:
        if not self.training:
            self._check_training()
        terminated, truncated, mask = self._episode_flags(terminated, truncated, mask)
        if td_error is None:
            raise ValueError(
                f"node '{self.node_name}' (GaussianActor) needs a TD error from a critic; "
                "wire it with critic=<critic node>"
            )
        b = self._buffers
        score_mu, score_s = self.scores()
        if active is not None:
            gate = active.reshape(score_s.shape).to(score_s.dtype)
            score_mu, score_s = score_mu * gate.unsqueeze(-1), score_s * gate
        trace, trace_sigma = b["trace"], b["trace_sigma"]
        trace.add_(score_mu)
        trace_sigma.add_(score_s)
        delta = td_error.unsqueeze(-1)  # [B, 1]
        if mask is not None:
            delta = delta * mask.unsqueeze(-1)
        alpha = self._step_size(b["alpha"], b["x_prev"], self.normalize_step, None)
        self._parameters["weight"].addcmul_(trace, (alpha * delta).unsqueeze(-1))
        if self.learn_sigma:
            log_sigma = self._parameters["log_sigma"]
            log_sigma.addcmul_(trace_sigma, b["alpha_sigma"] * delta)
            high = math.inf if self.sigma_max is None else math.log(self.sigma_max)
            log_sigma.clamp_(math.log(self.sigma_min), high)
        done = terminated if truncated is None else terminated | truncated
        decay = b["gamma"] * b["lam"] * (~done).unsqueeze(-1)  # [B, n]
        trace.mul_(decay.unsqueeze(-1))
        trace_sigma.mul_(decay)
        return None

    def reset(self, mask: torch.Tensor) -> None:
        keep = (~mask).to(self.trace.dtype)
        self.trace.mul_(keep.view(-1, 1, 1))
        self.trace_sigma.mul_(keep.view(-1, 1))

    def extra_repr(self) -> str:
        low, high = self.bounds
        return (
            f"{super().extra_repr()}, learn_sigma={self.learn_sigma}, "
            f"scale_mean_score={self.scale_mean_score}, low={low}, high={high}"
        )
