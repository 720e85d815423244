"""Actor units: stochastic policies updated from a TD error broadcast by a critic.

The actor half of actor-critic (Sutton & Barto 1998, Sec. 6.6 and 7.7). Each
unit keeps a policy over its inputs and an eligibility trace of the gradient
of its log-probability; the critic it is wired to supplies
``delta = r + gamma * v(s') - v(s)`` for the whole network (Theorem 1: every
CoMDP has the same state-value function, so one critic serves all). For the
transition whose first action was ``a`` drawn from input ``x``::

    z = gamma * lambda * z + grad log pi(a | x)     (only if the unit's output was used)
    theta += alpha * delta * z
    z = 0 if terminated or truncated

(The critic's TD error already bootstraps from the final state of a
truncated episode; the actor only clears its traces there.)

Two policies:

- :class:`BernoulliActor`: ``p = sigmoid(theta . x)``, ``a ~ Bernoulli(p)``,
  ``grad log pi(a | x) = (a - p) x``. With ``state_independent=True`` the
  input is ignored and only the bias is learned: the constant map of the
  paper's motor primitives (footnote 1 and Section 8).
- :class:`SoftmaxActor`: ``pi(k | x) = softmax(theta_k . x / tau)``,
  ``grad_{theta_k} log pi(a | x) = (1[a = k] - pi(k | x)) x / tau``.

The gradient is taken at the parameters the action was sampled with (cached at
``act`` time), so the update is exactly the on-policy score of the action
that was taken.

Greedy mode (``eval()``): the most likely output, with no draws: a Bernoulli
unit outputs 1 where ``p > 1/2`` (0 at ``p = 1/2`` exactly), a softmax unit
the first action of largest probability.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from coagents.node import BuildContext, OutputSpec
from coagents.units.base import Population


class _Actor(Population):
    """Shared build and update logic of the actor populations."""

    stochastic = True
    needs_td_error = True

    def __init__(
        self,
        n_units: int | Sequence[int],
        *,
        alpha,
        gamma,
        lam,
        state_independent: bool,
        bias: bool,
        in_features: int | None,
        init_std: float,
        kernel: str = "auto",
    ) -> None:
        super().__init__(
            n_units,
            bias=bias or state_independent,
            in_features=in_features,
            init_std=init_std,
            kernel=kernel,
        )
        self.state_independent = bool(state_independent)
        self._specs = dict(alpha=alpha, gamma=gamma, lam=lam)

    def _build_common(self, inputs: list[OutputSpec], ctx: BuildContext, per_unit: tuple):
        self._build_inputs(inputs, ctx, used=not self.state_independent)
        if self.state_independent and self.declared_in_features not in (None, 0):
            raise ValueError(f"node '{ctx.name}': a state_independent actor reads no inputs")
        self._hyper(self._specs["alpha"], ctx, "alpha", low=0.0)
        self._hyper(self._specs["gamma"], ctx, "gamma", low=0.0, high=1.0)
        self._hyper(self._specs["lam"], ctx, "lam", low=0.0, high=1.0)
        shape = (ctx.batch_size, self.n_units, *per_unit, self.input_dim)
        self.weight = self._init_weight(shape, ctx)
        self.register_buffer("trace", torch.zeros(shape, device=ctx.device, dtype=ctx.dtype))
        index = dict(device=ctx.device, dtype=torch.long)
        self.register_buffer("a_prev", torch.zeros(ctx.batch_size, self.n_units, **index))
        self.register_buffer("a_cur", torch.zeros(ctx.batch_size, self.n_units, **index))

    def _read(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        return self._read_inputs(() if self.state_independent else inputs)

    def _input_vector(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        return super()._input_vector(() if self.state_independent else inputs)

    def act_final(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """A sample at the final inputs of a truncated episode (for the nodes it feeds).

        An actor bootstraps from nothing itself (its TD error comes from the
        critic), so it caches nothing; in greedy mode, the greedy output.
        """
        if not self.training:
            return self._act_greedy(inputs)
        return self._sample(self._input_vector(inputs), noise)[0]

    def _shift_actions(self, action: torch.Tensor) -> None:
        # rebind instead of copying: the previous step's tensor becomes "prev"
        b = self._buffers
        b["a_prev"], b["a_cur"] = b["a_cur"], action

    def _score(self) -> torch.Tensor:
        """``grad log pi(a_prev | x_prev)`` with the weight's shape ``[B, n, ..., D]``."""
        raise NotImplementedError

    def learn(
        self, reward, terminated, truncated=None, *, td_error=None, active=None, mask=None
    ) -> None:
        if not self.training:
            self._check_training()
        terminated, truncated, mask = self._episode_flags(terminated, truncated, mask)
        # traces end with the episode either way; the bootstrap is the critic's
        done = terminated if truncated is None else terminated | truncated
        if td_error is None:
            raise ValueError(
                f"node '{self.node_name}' ({type(self).__name__}) needs a TD error from a "
                "critic; wire it with critic=<critic node>"
            )
        b = self._buffers
        score = self._score()
        unit = (score.shape[0], self.n_units) + (1,) * (score.dim() - 2)  # broadcast per unit
        if active is not None:
            score = score * active.reshape(unit)
        trace = b["trace"]
        trace.add_(score)
        step = self._step_size(b["alpha"], b["x_prev"], False, mask) * td_error.unsqueeze(-1)
        self._parameters["weight"].addcmul_(trace, step.view(unit))
        decay = b["gamma"] * b["lam"] * (~done).unsqueeze(-1)
        trace.mul_(decay.view(unit))
        return None

    def reset(self, mask: torch.Tensor) -> None:
        keep = (~mask).to(self.trace.dtype)
        self.trace.mul_(keep.view(-1, *([1] * (self.trace.dim() - 1))))


class BernoulliActor(_Actor):
    """Bernoulli-logistic actor units (binary outputs).

    Args:
        n_units: number of units or a unit shape (e.g. ``(10, 50)`` for ten
            motor primitives of 50 actuators); output ``[B, *unit_shape]``
            long in ``{0, 1}``.
        alpha, gamma, lam: per-unit hyperparameters (number or distribution).
        state_independent: learn a bias only and ignore the inputs.
        bias, in_features, init_std, kernel: see :class:`~coagents.units.base.Population`.

    Tensors: ``weight``/``trace`` ``[B, n, D]``; ``p_prev``/``p_cur`` ``[B, n]``
    (the firing probabilities the cached actions were drawn with).
    """

    def __init__(
        self,
        n_units: int | Sequence[int] = 1,
        *,
        alpha=0.1,
        gamma=0.99,
        lam=0.9,
        state_independent: bool = False,
        bias: bool = True,
        in_features: int | None = None,
        init_std: float = 0.0,
        kernel: str = "auto",
    ) -> None:
        super().__init__(
            n_units,
            alpha=alpha,
            gamma=gamma,
            lam=lam,
            state_independent=state_independent,
            bias=bias,
            in_features=in_features,
            init_std=init_std,
            kernel=kernel,
        )

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._build_common(inputs, ctx, per_unit=())
        zeros = dict(device=ctx.device, dtype=ctx.dtype)
        self.register_buffer("p_prev", torch.zeros(ctx.batch_size, self.n_units, **zeros))
        self.register_buffer("p_cur", torch.zeros(ctx.batch_size, self.n_units, **zeros))
        self.output = OutputSpec(self.unit_shape, n_actions=2)
        return self.output

    def noise_shape(self) -> tuple[int, ...]:
        return (self.batch_size, self.n_units)

    def probabilities(self, x: torch.Tensor | None = None) -> torch.Tensor:
        """Firing probabilities ``[B, *unit_shape]`` for input ``x`` ``[B, D]`` (default: now)."""
        x = self.x_cur if x is None else x
        logits = torch.matmul(self.weight, x.unsqueeze(-1)).squeeze(-1)
        return torch.sigmoid(logits).view(-1, *self.unit_shape)

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        if not self.training:
            return self._act_greedy(inputs)
        out, action, p = self._sample(self._read(inputs), noise)
        self._shift_actions(action)
        b = self._buffers
        b["p_prev"], b["p_cur"] = b["p_cur"], p
        return out

    def _sample(self, x: torch.Tensor, noise: torch.Tensor | None):
        """``(output, actions [B, n], p [B, n])`` drawn at input vectors ``x`` ``[B, D]``."""
        weight = self._parameters["weight"]
        if self.state_independent:
            p = torch.sigmoid(weight[..., 0])
        else:
            p = torch.sigmoid(torch.matmul(weight, x.unsqueeze(-1)).squeeze(-1))
        if noise is None:
            noise = torch.rand(p.shape, device=p.device, dtype=p.dtype)
        action = (noise.reshape(p.shape) < p).long()  # noise [B, n]
        return action.view(-1, *self.unit_shape), action, p

    def _act_greedy(self, inputs) -> torch.Tensor:
        """Greedy mode: 1 where ``p > 1/2``, i.e. where the logit is positive."""
        x = self._input_vector(inputs)
        logits = torch.matmul(self._parameters["weight"], x.unsqueeze(-1)).squeeze(-1)
        return (logits > 0).long().view(-1, *self.unit_shape)

    def _score(self) -> torch.Tensor:
        b = self._buffers
        centred = b["a_prev"].to(b["p_prev"].dtype) - b["p_prev"]  # [B, n]
        if self.state_independent:
            return centred.unsqueeze(-1)  # x = [1]
        return centred.unsqueeze(-1) * b["x_prev"].unsqueeze(1)


class SoftmaxActor(_Actor):
    """Softmax actor units over ``n_actions`` discrete outputs.

    Args:
        n_units: number of units or a unit shape; output ``[B, *unit_shape]``
            long in ``[0, n_actions)``.
        n_actions: outputs per unit.
        temperature: the softmax temperature ``tau`` per unit.
        alpha, gamma, lam, state_independent, bias, in_features, init_std: as
            for :class:`BernoulliActor`.
        kernel: ``"auto"`` or ``"eager"`` (softmax actors have no kernel).

    Tensors: ``weight``/``trace`` ``[B, n, A, D]``; ``pi_prev``/``pi_cur``
    ``[B, n, A]``.
    """

    def __init__(
        self,
        n_units: int | Sequence[int] = 1,
        n_actions: int = 2,
        *,
        alpha=0.1,
        gamma=0.99,
        lam=0.9,
        temperature=1.0,
        state_independent: bool = False,
        bias: bool = True,
        in_features: int | None = None,
        init_std: float = 0.0,
        kernel: str = "auto",
    ) -> None:
        super().__init__(
            n_units,
            alpha=alpha,
            gamma=gamma,
            lam=lam,
            state_independent=state_independent,
            bias=bias,
            in_features=in_features,
            init_std=init_std,
            kernel=kernel,
        )
        if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 2:
            raise ValueError(f"SoftmaxActor: n_actions must be an int >= 2, got {n_actions!r}")
        self.n_actions = n_actions
        self._specs["temperature"] = temperature

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._build_common(inputs, ctx, per_unit=(self.n_actions,))
        self._hyper(self._specs["temperature"], ctx, "temperature", low=0.0, low_inclusive=False)
        shape = (ctx.batch_size, self.n_units, self.n_actions)
        zeros = dict(device=ctx.device, dtype=ctx.dtype)
        self.register_buffer("pi_prev", torch.zeros(shape, **zeros))
        self.register_buffer("pi_cur", torch.zeros(shape, **zeros))
        self.output = OutputSpec(self.unit_shape, n_actions=self.n_actions)
        return self.output

    def noise_shape(self) -> tuple[int, ...]:
        return (self.batch_size, self.n_units, 1)

    def probabilities(self, x: torch.Tensor | None = None) -> torch.Tensor:
        """``pi(. | x)`` ``[B, *unit_shape, A]`` for input ``x`` ``[B, D]`` (default: current)."""
        x = self.x_cur if x is None else x
        B, n, A, D = self.weight.shape
        logits = torch.matmul(self.weight.view(B, n * A, D), x.unsqueeze(-1)).view(B, n, A)
        pi = torch.softmax(logits / self.temperature.unsqueeze(-1), dim=-1)
        return pi.view(B, *self.unit_shape, A)

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        if not self.training:
            return self._act_greedy(inputs)
        out, action, pi = self._sample(self._read(inputs), noise)
        self._shift_actions(action)
        b = self._buffers
        b["pi_prev"], b["pi_cur"] = b["pi_cur"], pi
        return out

    def _sample(self, x: torch.Tensor, noise: torch.Tensor | None):
        """``(output, actions [B, n], pi [B, n, A])`` drawn at input vectors ``x`` ``[B, D]``."""
        pi = self.probabilities(x).view(x.shape[0], self.n_units, self.n_actions)
        if noise is None:
            noise = torch.rand(self.noise_shape(), device=pi.device, dtype=pi.dtype)
        action = (pi.cumsum(-1) < noise).sum(-1).clamp_max_(self.n_actions - 1)
        return action.view(-1, *self.unit_shape), action, pi

    def _act_greedy(self, inputs) -> torch.Tensor:
        """Greedy mode: the first action of largest probability (largest logit)."""
        x = self._input_vector(inputs)
        B, n, A, D = self.weight.shape
        logits = torch.matmul(self.weight.view(B, n * A, D), x.unsqueeze(-1)).view(B, n, A)
        return logits.argmax(-1).view(-1, *self.unit_shape)

    def _score(self) -> torch.Tensor:
        taken = torch.nn.functional.one_hot(self.a_prev, self.n_actions).to(self.pi_prev.dtype)
        centred = (taken - self.pi_prev) / self.temperature.unsqueeze(-1)  # [B, n, A]
        return centred.unsqueeze(-1) * self.x_prev[:, None, None, :]
