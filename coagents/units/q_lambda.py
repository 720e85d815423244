"""Q(lambda) units with linear action values: Watkins's Q(lambda) or Sarsa(lambda).

Each unit ``i`` of replica ``b`` keeps one weight vector per action,
``Q_i(s, a) = w[b, i, a] . x(s)``, over the population's shared input ``x``
(the node's inputs plus a bias). A binary feature coagent of the paper is a
unit with two actions; the agent over ten motor primitives is a population of
one unit with ten actions.

Learning rule, for the transition ``(x, a, r, x', a')`` (``a'`` already drawn
from ``x'``, as in Algorithm 1)::

    delta = r + gamma * (1 - terminated) * target - w[a] . x
        target = max_b w[b] . x'     (watkins)   or   w[a'] . x'   (sarsa)
        where truncated: the same at the episode's final input x_f instead
        of x' (max_b w[b] . x_f, or w[a_f] . x_f with a_f drawn at x_f by
        act_final), as x' already starts the next episode
    z[a] += x                        (accumulating traces), or
    z[a] = x where x != 0, z[b != a] = 0 where x != 0   (replacing traces)
    w += alpha * delta * z
    z *= gamma * lambda              (sarsa; watkins: z = 0 if a' was exploratory)
    z = 0 if terminated or truncated

This is *Watkins's* Q(lambda): traces are cut after an exploratory action
(one that is not greedy with respect to the current Q(x', .); ties count as
greedy). Peng's / "naive" Q(lambda) never cuts; it is not implemented
under the name ``watkins``.

Exploration: epsilon-greedy (``epsilon`` per unit) or softmax over
``Q / temperature`` (``temperature`` per unit). Both draw from uniform noise
of :meth:`QLambda.noise_shape`, so tests can feed the same draws to a
population and to single units. Greedy mode (``eval()``): the first action
of maximal value, with no draws (ties go to the lowest index, whatever
``tie_break`` says for training).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from coagents.node import BuildContext, OutputSpec
from coagents.units.base import Population

EXPLORATION = ("epsilon_greedy", "softmax")


def _pick(q: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``q[..., action]``: values ``[B, n, A]`` at actions ``[B, n]`` -> ``[B, n]``."""
    # gather, also for two actions: ``torch.where`` over the strided views
    # q[..., 0] and q[..., 1] was several times slower for 32 x 1000 units.
    return q.gather(-1, action.unsqueeze(-1)).squeeze(-1)


ALGORITHMS = ("watkins", "sarsa")
TRACES = ("accumulating", "replacing")


def _check_choice(value: str, allowed: Sequence[str], what: str) -> str:
    if value not in allowed:
        raise ValueError(f"QLambda: {what} must be one of {list(allowed)}, got {value!r}")
    return value


class QLambda(Population):
    """A population of linear Q(lambda) learners with discrete outputs.

    Args:
        n_units: number of units (or a unit shape); output ``[B, *unit_shape]``
            of action indices (``torch.long``).
        n_actions: actions per unit (2 for a binary feature).
        alpha, gamma, lam, epsilon, temperature: per-unit hyperparameters, a
            number or a distribution (see :mod:`coagents.hyper`).
        exploration: ``"epsilon_greedy"`` or ``"softmax"``.
        algorithm: ``"watkins"`` (Q-learning target, traces cut after
            exploratory actions) or ``"sarsa"``.
        traces: ``"accumulating"`` or ``"replacing"``.
        normalize_step: divide ``alpha`` by ``||x||^2`` of the input at each
            update (normalised LMS), which makes ``alpha`` independent of how
            many features are on.
        tie_break: how epsilon-greedy picks among actions tied for the maximum
            (e.g. at zero initial weights): ``"random"`` (uniformly, from extra
            draws) or ``"first"`` (the lowest index; cheaper, for units whose
            random initial weights make ties improbable).
        init_value: initial value of every Q(s, a), through the bias weights
            (optimistic initial values drive exploration; Sutton & Barto 2.6).
        bias, in_features, init_std, kernel: see
            :class:`~coagents.units.base.Population` (epsilon-greedy
            exploration has a kernel, softmax runs this torch code).

    Tensors (``D`` = input length with bias, ``A`` = ``n_actions``):
        ``weight`` and ``trace`` ``[B, D, n * A]`` (input-major; see
        :meth:`unit_weights` for ``[B, n, A, D]``); per-unit
        hyperparameters ``[B, n]``; caches ``x_prev``/``x_cur`` ``[B, D]``,
        ``a_prev``/``a_cur`` ``[B, n]``, ``q_cur`` ``[B, n, A]``, ``q_max_cur``
        and ``greedy_cur`` ``[B, n]``.
    """

    stochastic = True

    def __init__(
        self,
        n_units: int | Sequence[int] = 1,
        n_actions: int = 2,
        *,
        alpha=0.1,
        gamma=0.99,
        lam=0.9,
        epsilon=0.05,
        temperature=1.0,
        exploration: str = "epsilon_greedy",
        algorithm: str = "watkins",
        traces: str = "accumulating",
        normalize_step: bool = False,
        tie_break: str = "random",
        init_value: float = 0.0,
        bias: bool = True,
        in_features: int | None = None,
        init_std: float = 0.0,
        kernel: str = "auto",
    ) -> None:
        super().__init__(
            n_units, bias=bias, in_features=in_features, init_std=init_std, kernel=kernel
        )
        self.tie_break = _check_choice(tie_break, ("random", "first"), "tie_break")
        if init_value != 0 and not bias:
            raise ValueError("QLambda: init_value sets the bias weights, so it needs bias=True")
        if not math.isfinite(init_value):
            raise ValueError(f"QLambda: init_value must be a finite number, got {init_value}")
        self.init_value = float(init_value)
        if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 2:
            raise ValueError(f"QLambda: n_actions must be an int >= 2, got {n_actions!r}")
        self.n_actions = n_actions
        self.exploration = _check_choice(exploration, EXPLORATION, "exploration")
        self.algorithm = _check_choice(algorithm, ALGORITHMS, "algorithm")
        self.traces = _check_choice(traces, TRACES, "traces")
        self.normalize_step = bool(normalize_step)
        self._specs = dict(
            alpha=alpha, gamma=gamma, lam=lam, epsilon=epsilon, temperature=temperature
        )

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._build_inputs(inputs, ctx)
        B, n, A, D = ctx.batch_size, self.n_units, self.n_actions, self.input_dim
        s = self._specs
        self._hyper(s["alpha"], ctx, "alpha", low=0.0)
        self._hyper(s["gamma"], ctx, "gamma", low=0.0, high=1.0)
        self._hyper(s["lam"], ctx, "lam", low=0.0, high=1.0)
        if self.exploration == "epsilon_greedy":
            self._hyper(s["epsilon"], ctx, "epsilon", low=0.0, high=1.0)
        else:
            self._hyper(s["temperature"], ctx, "temperature", low=0.0, low_inclusive=False)
        # Stored input-major, [B, D, n * A], so that evaluating all units is one
        # batched vector-matrix product over a contiguous row of n * A values.
        self.weight = self._init_weight((B, D, n * A), ctx)
        if self.init_value:
            self.weight.data[:, -1, :] += self.init_value  # Q(s, a) starts near init_value
        zeros = dict(device=ctx.device, dtype=ctx.dtype)
        self.register_buffer("trace", torch.zeros(B, D, n * A, **zeros))
        self.register_buffer("q_cur", torch.zeros(B, n, A, **zeros))
        self.register_buffer("q_max_cur", torch.zeros(B, n, **zeros))
        self.register_buffer("q_sa_prev", torch.zeros(B, n, **zeros))
        index = dict(device=ctx.device, dtype=torch.long)
        self.register_buffer("a_prev", torch.zeros(B, n, **index))
        self.register_buffer("a_cur", torch.zeros(B, n, **index))
        self.register_buffer("greedy_cur", torch.ones(B, n, device=ctx.device, dtype=torch.bool))
        self.output = OutputSpec(self.unit_shape, n_actions=A)
        return self.output

    def noise_shape(self) -> tuple[int, ...]:
        """``[B, n, k]`` uniform draws per step.

        Epsilon-greedy: draw ``u`` decides exploration (``u < epsilon``) and,
        when exploring, the random action ``floor(u / epsilon * A)`` (uniform
        given ``u < epsilon``, so one draw serves both); with random
        tie-breaking, draws ``1..A`` rank the actions tied for the maximum.
        Softmax: draw ``u`` samples the action by inverse CDF.
        """
        ties = self.n_actions if self.tie_break == "random" else 0
        if self.exploration == "softmax":
            ties = 0
        return (self.batch_size, self.n_units, 1 + ties)

    def q_values(self, x: torch.Tensor) -> torch.Tensor:
        """``Q(x, .)`` ``[B, n, A]`` for input vectors ``x`` ``[B, D]`` (bias included)."""
        q = torch.bmm(x.unsqueeze(1), self.weight)
        return q.view(x.shape[0], self.n_units, self.n_actions)

    def unit_weights(self) -> torch.Tensor:
        """The weights as ``[B, n, A, D]`` (a copy), for inspection and logging."""
        B, D, _ = self.weight.shape
        return self.weight.view(B, D, self.n_units, self.n_actions).permute(0, 2, 3, 1).clone()

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        if not self.training:
            return self._act_greedy(inputs)
        x = self._read_inputs(inputs)
        b = self._buffers  # plain dict access: this is the per-step hot path
        B, n, A = x.shape[0], self.n_units, self.n_actions
        # One pass over the weights evaluates both Q(x_prev, .) and Q(x_cur, .):
        # the weights will not change before the next ``learn``, which needs
        # Q(x_prev, a_prev) under exactly these weights.
        weight = self._parameters["weight"]
        both = torch.bmm(torch.stack((b["x_prev"], x), 1), weight).view(B, 2, n, A)
        q_prev, q = both[:, 0], both[:, 1]
        action, q_max = self._select(q, noise)
        # Rebind the caches instead of copying into them (the previous step's
        # tensors become the "prev" ones).
        b["a_prev"], b["a_cur"] = b["a_cur"], action
        b["q_sa_prev"] = _pick(q_prev, b["a_prev"])
        b["q_cur"], b["q_max_cur"] = q, q_max
        b["greedy_cur"] = _pick(q, action) >= q_max
        return action.view(-1, *self.unit_shape)

    def _select(self, q: torch.Tensor, noise: torch.Tensor | None):
        """Sampled actions ``[B, n]`` and ``max_a Q`` ``[B, n]`` for values ``q`` ``[B, n, A]``."""
        b = self._buffers
        A = self.n_actions
        if noise is None:
            noise = torch.rand(self.noise_shape(), device=q.device, dtype=q.dtype)
        u = noise[..., 0]
        if A == 2:  # binary units (the paper's features): elementwise, no reductions
            q_max, greedy = torch.maximum(q[..., 0], q[..., 1]), (q[..., 1] > q[..., 0]).long()
        else:
            q_max, greedy = q.max(-1)
        if self.exploration == "epsilon_greedy":
            if self.tie_break == "random":
                tied = torch.where(q == q_max.unsqueeze(-1), noise[..., 1:], -1.0)
                greedy = tied.argmax(-1)
            epsilon = b["epsilon"]
            random_action = (u / epsilon.clamp_min(1e-30) * A).long().clamp_max_(A - 1)
            action = torch.where(u < epsilon, random_action, greedy)
        else:
            probs = torch.softmax(q / b["temperature"].unsqueeze(-1), dim=-1)
            action = (probs.cumsum(-1) < u.unsqueeze(-1)).sum(-1).clamp_max_(A - 1)
        return action, q_max

    def _act_greedy(self, inputs) -> torch.Tensor:
        """Greedy mode: the first maximising action; no draws, no state changed."""
        q = self.q_values(self._input_vector(inputs))
        greedy = (q[..., 1] > q[..., 0]).long() if self.n_actions == 2 else q.argmax(-1)
        return greedy.view(-1, *self.unit_shape)

    def act_final(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """The action at the final inputs of a truncated episode; caches the bootstrap target.

        Watkins: ``max_a Q(x_f, a)``; Sarsa: ``Q(x_f, a_f)`` for the action
        ``a_f`` drawn here (with ``noise`` as :meth:`act` draws it). Computed
        by this torch code also where the network runs the population on its
        kernel (a rare step), under the weights the next ``learn`` bootstraps with.
        """
        if not self.training:
            return self._act_greedy(inputs)
        q = self.q_values(self._input_vector(inputs))
        action, q_max = self._select(q, noise)
        target = q_max if self.algorithm == "watkins" else _pick(q, action)
        self.__dict__["_final_target"] = target.contiguous()
        return action.view(-1, *self.unit_shape)

    def learn(
        self, reward, terminated, truncated=None, *, td_error=None, active=None, mask=None
    ) -> torch.Tensor:
        if not self.training:
            self._check_training()
        terminated, truncated, mask = self._episode_flags(terminated, truncated, mask)
        final = self._take_final("_final_target", truncated)  # [B, n] or None
        b = self._buffers
        x, weight, trace = b["x_prev"], self._parameters["weight"], b["trace"]
        B, D, _ = weight.shape
        n, A = self.n_units, self.n_actions
        watkins = self.algorithm == "watkins"
        target = b["q_max_cur"] if watkins else _pick(b["q_cur"], b["a_cur"])
        gamma = b["gamma"]
        not_done = (~terminated).unsqueeze(-1)
        keep = not_done  # traces survive the step
        if final is not None:  # truncated replicas bootstrap at their final input
            cut = truncated.unsqueeze(-1)
            target = torch.where(cut, final, target)
            keep = not_done & ~cut
        discount = gamma * not_done  # [B, n]
        delta = torch.addcmul(reward.unsqueeze(-1), discount, target).sub_(b["q_sa_prev"])

        a_prev = b["a_prev"]
        if A == 2:
            second = a_prev.to(x.dtype)
            taken = torch.stack((1.0 - second, second), -1)
        else:
            taken = torch.zeros(B, n, A, device=x.device, dtype=x.dtype)
            taken.scatter_(-1, a_prev.unsqueeze(-1), 1.0)
        if active is not None:
            taken.mul_(active.reshape(B, n, 1))
        taken = taken.view(B, 1, n * A)
        if self.traces == "accumulating":
            trace.addcmul_(x.unsqueeze(-1), taken)
        else:
            # replacing: for every input entry that is on, the taken action's
            # trace becomes x and the other actions' traces are cleared.
            acted = taken.view(B, 1, n, A).sum(-1, keepdim=True).expand(B, 1, n, A)
            on = (x != 0).view(B, D, 1, 1) & (acted > 0)
            replaced = (taken.view(B, 1, n, A) * x.view(B, D, 1, 1)).reshape(B, D, n * A)
            trace.copy_(torch.where(on.reshape(B, D, n * A), replaced, trace))

        # Per-unit factors are expanded to one per (unit, action) column first:
        # broadcasting over the innermost axis of size A is far slower.
        step = self._step_size(b["alpha"], x, self.normalize_step, mask) * delta
        weight.addcmul_(trace, self._per_column(step))
        decay = gamma * b["lam"] * keep
        if watkins:
            decay = decay * b["greedy_cur"]
        trace.mul_(self._per_column(decay))
        return delta

    def _per_column(self, per_unit: torch.Tensor) -> torch.Tensor:
        """``[B, n]`` -> ``[B, 1, n * A]``, each unit's value repeated for its actions."""
        B, n, A = per_unit.shape[0], self.n_units, self.n_actions
        return per_unit.unsqueeze(-1).expand(B, n, A).reshape(B, 1, n * A)

    def reset(self, mask: torch.Tensor) -> None:
        self.trace.mul_((~mask).to(self.trace.dtype).view(-1, 1, 1))

    def extra_repr(self) -> str:
        return (
            f"{super().extra_repr()}, n_actions={self.n_actions}, algorithm={self.algorithm}, "
            f"exploration={self.exploration}, traces={self.traces}"
        )
