"""A new unit kind, written from scratch: linear Expected Sarsa units (the worked
example of docs/new_unit.md).

    python examples/expected_sarsa.py --episodes 60 --trials 4

Each unit ``i`` of replica ``b`` keeps one weight vector per action,
``Q_i(s, a) = w[b, i, a] . x(s)``, over the node's inputs flattened and
concatenated (plus a constant 1 for the bias), and acts epsilon-greedily.
Expected Sarsa (van Seijen, van Hasselt, Whiteson & Wiering 2009; Sutton &
Barto 2018, 6.6) bootstraps from the *expected* value of the next state under
the unit's own epsilon-greedy policy instead of the value of the action drawn
there, which removes the variance of that draw::

    pi(a | x) = epsilon / A + (1 - epsilon) 1[a = argmax_b Q(x, b)]
    V(x) = sum_a pi(a | x) Q(x, a) = epsilon mean_a Q(x, a) + (1 - epsilon) max_a Q(x, a)
    delta = r + gamma (1 - terminated) V(x') - Q(x, a)
        (truncated: V(x_f) at the episode's final input, cached by act_final)
    w[a] += alpha [/ |x|^2] delta x          (one-step: no eligibility traces)

Choices the sources leave open, and ours: ties for the maximum go to the
lowest action index, in acting and in V alike (so V is exactly the expectation
of the policy that acts); one uniform draw ``u`` per unit and step decides
both whether to explore (``u < epsilon``) and which action
(``floor(u / epsilon * A)``), as :class:`coagents.units.QLambda` does.

The unit is built on the public node interface only (:class:`coagents.node.Node`,
:func:`coagents.hyper.sample_hyper`), so it runs on the eager torch path on
any device and dtype; it has no native kernel. Its tests:
``tests/test_example_expected_sarsa.py``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import torch

from coagents.hyper import sample_hyper
from coagents.node import BuildContext, Node, OutputSpec


class ExpectedSarsa(Node):
    """A population of ``n_units`` linear Expected Sarsa units with ``n_actions`` actions.

    Args:
        n_units: number of units; output ``[B, n_units]`` of action indices (long).
        n_actions: actions per unit (>= 2).
        alpha, gamma, epsilon: per-unit hyperparameters, a number or a
            distribution of :mod:`coagents.hyper` (one draw per unit and replica).
        normalize_step: divide ``alpha`` by ``|x|^2`` of the input (normalised LMS).
        bias: append a constant 1 to the input vector.

    Tensors (``D`` = input length with the bias, ``A`` = ``n_actions``):
    ``weight`` ``[B, n, A, D]``; ``alpha``, ``gamma``, ``epsilon`` ``[B, n]``;
    caches ``x_prev``/``x_cur`` ``[B, D]`` (the inputs at ``s`` and ``s'``) and
    ``a_prev``/``a_cur`` ``[B, n]`` (the actions taken there).
    """

    learns = True  # has a local rule: the network calls learn()
    stochastic = True  # act() consumes uniform draws of noise_shape()
    needs_td_error = False  # computes its own TD error (no critic= in the wiring)
    is_critic = False

    def __init__(
        self,
        n_units: int = 1,
        n_actions: int = 2,
        *,
        alpha=0.1,
        gamma=0.99,
        epsilon=0.1,
        normalize_step: bool = False,
        bias: bool = True,
    ) -> None:
        super().__init__()
        # configuration only: tensors are allocated in build(), when the inputs are known
        for name, value, least in (("n_units", n_units, 1), ("n_actions", n_actions, 2)):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"ExpectedSarsa: {name} must be an int >= {least}, got {value!r}")
        self.n_units, self.n_actions = n_units, n_actions
        self.normalize_step, self.bias = bool(normalize_step), bool(bias)
        self._specs = dict(alpha=alpha, gamma=gamma, epsilon=epsilon)
        self._final_value: torch.Tensor | None = None  # V(x_f), from act_final to learn

    # -- building -------------------------------------------------------------------
    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)  # sets batch_size and node_name; refuses a second build
        B, n, A = ctx.batch_size, self.n_units, self.n_actions
        D = sum(spec.features for spec in inputs) + int(self.bias)
        if D == 0:
            raise ValueError(f"node '{ctx.name}' (ExpectedSarsa): no inputs and bias=False")
        real = dict(device=ctx.device, dtype=ctx.dtype)
        limits = dict(alpha=dict(low=0.0), gamma=dict(low=0.0, high=1.0))
        limits["epsilon"] = dict(low=0.0, high=1.0)
        for name, spec in self._specs.items():  # build-time draws: ctx.generator only
            value = sample_hyper(
                spec, (B, n), ctx.generator, name=f"{ctx.name}.{name}", **limits[name], **real
            )
            self.register_buffer(name, value)
        # parameters and buffers land in state_dict(): checkpoints and select_trials() work
        self.weight = torch.nn.Parameter(torch.zeros(B, n, A, D, **real), requires_grad=False)
        x = torch.zeros(B, D, **real)
        if self.bias:
            x[:, -1] = 1.0
        self.register_buffer("x_prev", x.clone())
        self.register_buffer("x_cur", x)
        index = dict(device=ctx.device, dtype=torch.long)
        self.register_buffer("a_prev", torch.zeros(B, n, **index))
        self.register_buffer("a_cur", torch.zeros(B, n, **index))
        self.output = OutputSpec((n,), n_actions=A)
        return self.output

    def noise_shape(self) -> tuple[int, ...]:
        """One uniform draw per unit and step: ``[B, n]``."""
        return (self.batch_size, self.n_units)

    # -- values and the policy ----------------------------------------------------------
    def input_vector(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        """The inputs flattened, concatenated and cast, plus the bias: ``[B, D]``."""
        ref = self.x_cur
        parts = [value.reshape(value.shape[0], -1).to(ref.dtype) for value in inputs]
        if self.bias:
            parts.append(torch.ones(ref.shape[0], 1, device=ref.device, dtype=ref.dtype))
        x = torch.cat(parts, 1)
        if x.shape != ref.shape:
            raise ValueError(
                f"node '{self.node_name}' (ExpectedSarsa): inputs give {tuple(x.shape)}, "
                f"expected {tuple(ref.shape)}"
            )
        return x

    def q_values(self, x: torch.Tensor) -> torch.Tensor:
        """``Q(x, .)`` ``[B, n, A]`` for input vectors ``x`` ``[B, D]``."""
        return torch.einsum("bnad,bd->bna", self.weight, x)

    def expected_value(self, q: torch.Tensor) -> torch.Tensor:
        """``V(x) = sum_a pi(a | x) Q(x, a)`` ``[B, n]`` under the epsilon-greedy policy."""
        epsilon = self.epsilon
        return epsilon * q.mean(-1) + (1.0 - epsilon) * q.max(-1).values

    def _sample(self, q: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        if noise is None:
            noise = torch.rand(self.noise_shape(), device=q.device, dtype=q.dtype)
        u = noise.reshape(q.shape[:2])
        greedy = q.argmax(-1)  # ties: the first maximum
        explore = (u / self.epsilon.clamp_min(1e-30) * self.n_actions).long()
        return torch.where(u < self.epsilon, explore.clamp_max(self.n_actions - 1), greedy)

    # -- the learner protocol -----------------------------------------------------------
    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        x = self.input_vector(inputs)
        if not self.training:  # greedy mode: the first best action; no draws, no state
            return self.q_values(x).argmax(-1)
        action = self._sample(self.q_values(x), noise)
        # s' becomes s: the transition learn() will see is (x_prev, a_prev) -> x_cur
        self.x_prev, self.x_cur = self.x_cur, x
        self.a_prev, self.a_cur = self.a_cur, action
        return action

    def act_final(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """At the final inputs of truncated episodes: cache ``V(x_f)``; no other state changes."""
        x = self.input_vector(inputs)
        q = self.q_values(x)
        if not self.training:
            return q.argmax(-1)
        self._final_value = self.expected_value(q)
        return self._sample(q, noise)  # an output for the nodes downstream

    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None = None,
        *,
        td_error: torch.Tensor | None = None,
        active: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One Expected Sarsa update from the last transition; returns delta ``[B, n]``."""
        self._check_training()
        final, self._final_value = self._final_value, None  # consumed by this learn
        x = self.x_prev
        q_sa = self.q_values(x).gather(-1, self.a_prev.unsqueeze(-1)).squeeze(-1)  # [B, n]
        v_next = self.expected_value(self.q_values(self.x_cur))
        if truncated is not None and bool(truncated.any()):
            if final is None:
                raise RuntimeError(
                    f"node '{self.node_name}': replicas were truncated but act_final() gave no "
                    "value at their final inputs; call act_final (the network does) first"
                )
            v_next = torch.where(truncated.unsqueeze(-1), final, v_next)
        not_done = (~terminated).unsqueeze(-1).to(x.dtype)
        delta = reward.unsqueeze(-1) + self.gamma * not_done * v_next - q_sa
        step = self.alpha * delta  # [B, n]
        if self.normalize_step:
            step = step / x.square().sum(-1, keepdim=True).clamp_min(1e-12)
        if active is not None:  # credit gating: only units whose output was used learn
            step = step * active.reshape(step.shape).to(step.dtype)
        if mask is not None:  # frozen replicas keep their weights
            step = step * mask.unsqueeze(-1).to(step.dtype)
        taken = torch.nn.functional.one_hot(self.a_prev, self.n_actions).to(x.dtype)
        # w[b, i, a] += step[b, i] 1[a = a_prev] x[b]
        self.weight.add_((step.unsqueeze(-1) * taken).unsqueeze(-1) * x[:, None, None, :])
        return delta

    def reset(self, mask: torch.Tensor) -> None:
        """Nothing to clear: a one-step rule keeps no eligibility traces."""

    def extra_repr(self) -> str:
        return f"units={self.n_units}, n_actions={self.n_actions}, bias={self.bias}"


# -- a demonstration: the unit as the agent of a network on CartPole ---------------------


def build_network(alpha: float = 0.3, epsilon: float = 0.1):
    """A Fourier basis of CartPole's observation and one Expected Sarsa agent over it."""
    from coagents.network import CoagentNetwork, Wire
    from coagents.nodes import BasisNode

    bounds = dict(low=[-2.4, -3.0, -0.21, -3.5], high=[2.4, 3.0, 0.21, 3.5])
    agent = ExpectedSarsa(1, 2, alpha=alpha, gamma=0.99, epsilon=epsilon, normalize_step=True)
    return CoagentNetwork(
        {
            "basis": Wire(BasisNode("fourier", order=3, coupled=True, **bounds), ["obs"]),
            "agent": Wire(agent, ["basis"]),  # no critic=: the unit makes its own TD error
        },
        output="agent",
    )


def main() -> None:
    from coagents.vector_env import make_vector_env

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=60, help="episodes per trial")
    parser.add_argument("--trials", type=int, default=4, help="independent trials, batched")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(1)  # small tensors: one thread is fastest (see the README)
    env = make_vector_env("CartPole-v1", args.trials)
    net = build_network().setup(
        env.single_observation_space, env.single_action_space, batch_size=args.trials,
        seed=args.seed,
    )  # fmt: skip
    lengths: list[list[int]] = [[] for _ in range(args.trials)]
    steps = torch.zeros(args.trials, dtype=torch.long)
    action = net.act(env.reset(seed=args.seed))
    while min(len(done) for done in lengths) < args.episodes:
        obs, reward, terminated, truncated, info = env.step(action.view(-1))  # [B, 1] -> [B]
        final_obs = info["final_obs"] if bool(truncated.any()) else None
        action = net.act(obs, final_obs=final_obs)
        net.learn(reward, terminated, truncated)
        steps += 1
        for trial in (terminated | truncated).nonzero().flatten().tolist():
            lengths[trial].append(int(steps[trial]))
            steps[trial] = 0
    block = max(args.episodes // 6, 1)
    for start in range(0, args.episodes, block):
        values = [n for trial in lengths for n in trial[start : start + block]]
        print(f"episodes {start + 1:4d}+: mean length {sum(values) / len(values):6.1f}")


if __name__ == "__main__":
    main()
