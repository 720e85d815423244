"""A linear TD(lambda) critic that computes the TD error and broadcasts it.

Theorem 1 of the paper: the state-value function of every CoMDP equals that of
the base MDP, so a single critic can evaluate the whole network and broadcast
its TD error to every actor wired to it ("much like the dopamine system").

For the transition ``(x, r, x')``::

    delta = r + gamma * (1 - terminated) * w . x' - w . x
        (where truncated: w . x_f, the value at the episode's final input,
        cached by act_final, instead of w . x')
    z = gamma * lambda * z + x          (accumulating; replacing: z = x where x != 0)
    w += alpha * delta * z
    z = 0 if terminated or truncated

Both values use the current weights. The critic's output is its value
estimate ``v(x)`` ``[B, 1]`` at ``act`` time, which other nodes may read (in
greedy mode too: it is deterministic).
"""

from __future__ import annotations

import torch

from coagents.node import BuildContext, OutputSpec
from coagents.units.base import Population


class TDCritic(Population):
    """One TD(lambda) value learner per replica.

    Args:
        alpha, gamma, lam: hyperparameters (number or distribution; one draw
            per replica).
        traces: ``"accumulating"`` or ``"replacing"``.
        normalize_step: divide ``alpha`` by ``||x||^2`` (normalised LMS).
        bias, in_features, init_std, kernel: see :class:`~coagents.units.base.Population`.

    Tensors: ``weight``/``trace`` ``[B, D]``; hyperparameters ``[B, 1]``.
    """

    is_critic = True

    def __init__(
        self,
        *,
        alpha=0.1,
        gamma=0.99,
        lam=0.9,
        traces: str = "accumulating",
        normalize_step: bool = False,
        bias: bool = True,
        in_features: int | None = None,
        init_std: float = 0.0,
        kernel: str = "auto",
    ) -> None:
        super().__init__(1, bias=bias, in_features=in_features, init_std=init_std, kernel=kernel)
        if traces not in ("accumulating", "replacing"):
            raise ValueError(
                f"TDCritic: traces must be 'accumulating' or 'replacing', got {traces!r}"
            )
        self.traces = traces
        self.normalize_step = bool(normalize_step)
        self._specs = dict(alpha=alpha, gamma=gamma, lam=lam)

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._build_inputs(inputs, ctx)
        for name, limits in (
            ("alpha", dict(low=0.0)),
            ("gamma", dict(low=0.0, high=1.0)),
            ("lam", dict(low=0.0, high=1.0)),
        ):
            self._hyper(self._specs[name], ctx, name, **limits)
        self.weight = self._init_weight((ctx.batch_size, self.input_dim), ctx)
        self.register_buffer("trace", torch.zeros_like(self.weight.data))
        self.output = OutputSpec((1,))
        return self.output

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """``v(x)`` ``[B]`` for input vectors ``x`` ``[B, D]``."""
        return torch.bmm(x.unsqueeze(1), self.weight.unsqueeze(-1)).view(-1)

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        if not self.training:  # greedy mode: the value, no caches touched
            return self.value(self._input_vector(inputs)).unsqueeze(-1)
        return self.value(self._read_inputs(inputs)).unsqueeze(-1)

    def act_final(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """``v(x_f)`` ``[B, 1]`` at the final inputs of a truncated episode, cached for learn."""
        value = self.value(self._input_vector(inputs))
        if self.training:
            self.__dict__["_final_value"] = value.contiguous()
        return value.unsqueeze(-1)

    def learn(
        self, reward, terminated, truncated=None, *, td_error=None, active=None, mask=None
    ) -> torch.Tensor:
        if not self.training:
            self._check_training()
        terminated, truncated, mask = self._episode_flags(terminated, truncated, mask)
        final = self._take_final("_final_value", truncated)  # [B] or None
        b = self._buffers
        x, trace, weight = b["x_prev"], b["trace"], self._parameters["weight"]
        both = torch.bmm(torch.stack((x, b["x_cur"]), 1), weight.unsqueeze(-1))  # [B, 2, 1]
        v, v_next = both[:, 0, 0], both[:, 1, 0]
        discount = b["gamma"][:, 0] * ~terminated
        keep = discount  # the traces' factor besides lambda
        if final is not None:  # truncated replicas bootstrap at their final input
            v_next = torch.where(truncated, final, v_next)
            keep = discount * ~truncated
        delta = torch.addcmul(reward, discount, v_next).sub_(v)  # [B]
        if self.traces == "accumulating":
            trace.add_(x)
        else:
            trace.copy_(torch.where(x != 0, x, trace))
        step = self._step_size(b["alpha"], x, self.normalize_step, mask)[:, 0] * delta
        weight.addcmul_(trace, step.unsqueeze(-1))
        trace.mul_((keep * b["lam"][:, 0]).unsqueeze(-1))
        return delta

    def reset(self, mask: torch.Tensor) -> None:
        self.trace.mul_((~mask).to(self.trace.dtype).unsqueeze(-1))

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, bias={self.bias}, traces={self.traces}"
