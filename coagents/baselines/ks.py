"""Kohl & Stone (2004) finite-difference policy gradient ("K&S"), batched over replicas.

One iteration, for parameters ``theta`` in ``R^N`` (``N = U m``: every unit's
weights over the basis), step length ``eta`` and perturbation size ``epsilon``:

1. ``t`` perturbed policies ``R_i = theta + epsilon * s_i`` with every sign
   ``s_in`` drawn uniformly from ``{+1, 0, -1}``;
2. each ``R_i`` is evaluated for ``episodes_per_policy`` episodes (1 by
   default, as Kohl & Stone ran it) and scored by the mean episode score;
3. for every dimension ``n``: ``S+``, ``S0``, ``S-`` are the mean scores of
   the ``R_i`` whose ``s_in`` was ``+1``, ``0``, ``-1``;
   ``A_n = 0`` if ``S0 > S+`` and ``S0 > S-`` (the unperturbed value strictly
   best), else ``A_n = S+ - S-``;
4. ``theta <- theta + eta A / ||A||_2`` (a step of fixed L2 length ``eta``).

Guards: a dimension with an empty group (no ``R_i`` drew that sign) gets
``A_n = 0`` (``empty_zero_group="skip"``, the default; with
``empty_zero_group="difference"`` only an empty ``+`` or ``-`` group skips the
dimension and an empty ``0`` group just disables the zero test). If ``A = 0``
the step is skipped (counted in ``skipped``). With the default rule ``t = 1``
and ``t = 2`` can never update (three groups need three policies); with
``"difference"``, ``t = 2`` can.

Scores (``score``): ``"return"`` (the undiscounted sum of rewards, the
default), ``"discounted_return"`` (with ``gamma``) or ``"neg_steps"`` (minus
the episode length). On the LIDAR room use ``"neg_steps"`` (conf/baseline/ks.yaml
does): its shaping reward ``gamma Phi(s') - Phi(s)`` adds ``(1 - gamma) c |p -
(3, 6)|^2 >= 0`` per step to the undiscounted return, so longer episodes score
*higher*; and its discounted return telescopes to about ``-Phi(s_0)`` once
episodes are much longer than ``1 / (1 - gamma)``, a function of the start
state only. Minus the step count is what the paper's Figure 2 measures.

Batching: each replica runs its own iterations; all per-replica state is a
tensor with a leading ``B``, and the only per-step work is accumulating the
episode score (the per-dimension statistics change only at episode ends).

Episode ends come from ``learn(reward, terminated, truncated)``: both end the
evaluation episode. K&S has no value estimate to bootstrap from, so a
truncated episode is scored by what it collected up to the cut, as Kohl &
Stone scored their fixed-length trials; ``final_obs`` given to ``act`` is
not used. Because the trainer samples the
first action of a new episode (``act``) *before* it reports the end of the
previous one (``learn``), that action was drawn from the previous
perturbation; with ``resample_first_action=True`` (default) ``learn``
redraws it in place, in the action tensor the last ``act`` returned, for the
replicas that switched policy, so every episode is run entirely by the policy
it scores (the trainer steps the environment with that same tensor). Callers
that copy the action before ``learn`` see the previous policy's draw for that
one step.

Greedy mode (``eval()``): the unperturbed policy ``theta``'s likelier actions
(1 where ``p > 1/2``), no draws, no state changed; ``learn`` raises.

Everything (``theta``, the current signs, the group sums and counts, the
running episode scores, counters, the generator) is in ``state_dict``.
"""

from __future__ import annotations

import torch

from coagents.baselines.policy import (
    BernoulliLogisticPolicy,
    check_spaces,
    make_basis,
    parse_basis,
)
from coagents.learner import check_batch_size

SCORES = ("return", "discounted_return", "neg_steps")
EMPTY_ZERO_RULES = ("skip", "difference")
#: the order of the three groups along the statistics' group axis
MINUS, ZERO, PLUS = 0, 1, 2


def ks_step(
    sums: torch.Tensor,
    counts: torch.Tensor,
    eta: float,
    empty_zero_group: str = "skip",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The K&S step from per-dimension group statistics.

    Args:
        sums, counts: ``[..., 3, N]`` score sums and policy counts of the groups
            ``-epsilon``, ``0``, ``+epsilon`` (in that order) for every dimension.
        eta: the step's L2 length.
        empty_zero_group: ``"skip"`` (any empty group zeroes the dimension) or
            ``"difference"`` (an empty 0 group only disables the zero test).

    Returns:
        ``(step [..., N], applied [...])``: ``eta A / ||A||`` (0 where ``A = 0``)
        and whether ``A != 0``.
    """
    if empty_zero_group not in EMPTY_ZERO_RULES:
        raise ValueError(f"empty_zero_group must be one of {EMPTY_ZERO_RULES}")
    counts = counts.to(sums.dtype)
    means = sums / counts.clamp_min(1)
    s_minus, s_zero, s_plus = means.unbind(-2)
    have = counts > 0
    have_minus, have_zero, have_plus = have.unbind(-2)
    zero_best = have_zero & (s_zero > s_plus) & (s_zero > s_minus)
    keep = have_plus & have_minus & ~zero_best
    if empty_zero_group == "skip":
        keep &= have_zero
    a = torch.where(keep, s_plus - s_minus, torch.zeros_like(s_plus))
    norm = torch.linalg.vector_norm(a, dim=-1, keepdim=True)
    applied = norm.squeeze(-1) > 0
    step = torch.where(norm > 0, a * (eta / norm.clamp_min(torch.finfo(a.dtype).tiny)), 0.0)
    return step, applied


class KohlStone(torch.nn.Module):
    """K&S over Bernoulli-logistic actuators on a fixed basis; a learner (coagents.learner).

    Args:
        basis: ``"identity"`` (with a bias), ``"fourier"`` or ``"polynomial"``
            (uncoupled), optionally with the order: ``"fourier:2"``.
        order: the basis order ``n`` (unless given in ``basis``).
        t: perturbed policies per iteration.
        eta: the L2 length of every step.
        epsilon: the perturbation of each parameter.
        episodes_per_policy: evaluation episodes per perturbed policy.
        score: ``"return"``, ``"discounted_return"`` or ``"neg_steps"``.
        gamma: the discount of ``"discounted_return"``.
        empty_zero_group: ``"skip"`` or ``"difference"`` (see the module docs).
        resample_first_action: redraw a new episode's first action from its
            own policy (see the module docs).
        obs_low, obs_high: basis bounds for unbounded observation spaces.
        out_of_bounds: ``"clip"`` or ``"raise"`` for inputs outside the bounds.
    """

    def __init__(
        self,
        *,
        basis: str = "fourier",
        order: int = 1,
        t: int = 10,
        eta: float = 0.1,
        epsilon: float = 0.1,
        episodes_per_policy: int = 1,
        score: str = "return",
        gamma: float = 0.99,
        empty_zero_group: str = "skip",
        resample_first_action: bool = True,
        obs_low=None,
        obs_high=None,
        out_of_bounds: str = "clip",
    ) -> None:
        super().__init__()
        self.kind, self.order = parse_basis(basis, order)
        for name, value in (("t", t), ("episodes_per_policy", episodes_per_policy)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        for name, value in (("eta", eta), ("epsilon", epsilon)):
            if not float(value) > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {score!r}")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        if empty_zero_group not in EMPTY_ZERO_RULES:
            raise ValueError(
                f"empty_zero_group must be one of {EMPTY_ZERO_RULES}, got {empty_zero_group!r}"
            )
        self.t, self.eta, self.epsilon = t, float(eta), float(epsilon)
        self.episodes_per_policy, self.score_kind, self.gamma = (
            episodes_per_policy,
            score,
            float(gamma),
        )
        self.empty_zero_group = empty_zero_group
        self.resample_first_action = bool(resample_first_action)
        self.obs_low, self.obs_high, self.out_of_bounds = obs_low, obs_high, out_of_bounds
        self.batch_size = 0
        self.generator: torch.Generator | None = None
        self.nodes = torch.nn.ModuleDict()
        self._acts = 0
        self._last_phi: torch.Tensor | None = None
        self._last_action: torch.Tensor | None = None

    # -- building ---------------------------------------------------------------------
    def setup(
        self,
        observation_space,
        action_space,
        *,
        batch_size: int = 1,
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> KohlStone:
        """Allocate everything for ``batch_size`` replicas; run-time draws use ``seed + 1``."""
        check_batch_size(batch_size)
        _, n_units, self.discrete = check_spaces(observation_space, action_space, "K&S")
        device = torch.device(device)
        basis = make_basis(
            self.kind, self.order, observation_space, self.obs_low, self.obs_high,
            self.out_of_bounds,
        )  # fmt: skip
        B = self.batch_size = batch_size
        self.device, self.dtype = device, dtype
        self.nodes["policy"] = BernoulliLogisticPolicy(basis, n_units, B, device, dtype)
        N = self.n_parameters = self.policy.n_parameters
        self.generator = torch.Generator(device=device).manual_seed(int(seed) + 1)
        longs = dict(device=device, dtype=torch.long)
        f64 = dict(device=device, dtype=torch.float64)
        self.register_buffer("signs", torch.zeros(B, N, device=device, dtype=torch.int8))
        self.register_buffer("group_sum", torch.zeros(B, 3, N, **f64))
        self.register_buffer("group_count", torch.zeros(B, 3, N, device=device, dtype=torch.int32))
        self.register_buffer("evaluated", torch.zeros(B, **longs))  # policies done this iteration
        self.register_buffer("policy_episodes", torch.zeros(B, **longs))
        self.register_buffer("policy_score", torch.zeros(B, **f64))
        self.register_buffer("episode_score", torch.zeros(B, **f64))
        self.register_buffer("episode_discount", torch.ones(B, **f64))
        self.register_buffer("iterations", torch.zeros(B, **longs))  # steps applied
        self.register_buffer("skipped", torch.zeros(B, **longs))  # iterations with A = 0
        self._draw_signs(torch.ones(B, dtype=torch.bool, device=device))
        self._acts = 0
        return self

    @property
    def policy(self) -> BernoulliLogisticPolicy:
        return self.nodes["policy"]

    def _check_setup(self) -> None:
        if self.generator is None:
            raise RuntimeError("the learner is not set up; call setup(...) first")

    def _draw_signs(self, rows: torch.Tensor) -> None:
        draws = torch.randint(
            -1, 2, self.signs.shape, generator=self.generator, device=self.device
        ).to(torch.int8)
        self.signs.copy_(torch.where(rows.unsqueeze(-1), draws, self.signs))

    def evaluation_weight(self) -> torch.Tensor:
        """The weights of the policies under evaluation, ``theta + epsilon s`` ``[B, U, m]``."""
        w = self.policy.weight
        return w + self.epsilon * self.signs.view(w.shape).to(w.dtype)

    # -- the learner protocol ---------------------------------------------------------
    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        *,
        final_obs: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Sample the evaluated policy at ``obs`` ``[B, d]``: 0/1 long ``[B, U]``.

        ``noise`` optionally gives the uniform draws ``[B, U]`` (``a = noise < p``).
        ``final_obs`` is accepted for the learner protocol and not needed (no
        bootstrap). In greedy mode: ``theta``'s likelier actions.
        """
        self._check_setup()
        if not self.training:
            phi = self.policy.features(obs)
            return (torch.bmm(self.policy.weight, phi.unsqueeze(-1)).squeeze(-1) > 0).long()
        phi = self.policy.features(obs)
        p = self.policy.probabilities(phi, self.evaluation_weight())
        if noise is None:
            noise = torch.rand(p.shape, generator=self.generator, device=self.device, dtype=p.dtype)
        action = self.policy.sample(p, noise)
        self._acts += 1
        self._last_phi, self._last_action = phi, action
        return action

    @torch.no_grad()
    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None,
        *,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Add the step to the running episode score; at episode ends, score and maybe step.

        An episode ends where ``terminated`` or ``truncated`` (``None``: none
        truncated). Returns ``{}``: K&S has no per-step learning signal.
        """
        self._check_setup()
        if not self.training:
            raise RuntimeError("K&S is in greedy (eval) mode; call train() before learn()")
        if self._acts < 2:
            raise RuntimeError(
                "learn() needs a transition: call act() on the first observation and again on "
                "the next one before learning"
            )
        live = self._mask(mask)
        reward = reward.reshape(self.batch_size).to(self.device, torch.float64)
        done = terminated if truncated is None else terminated | truncated
        done = done.reshape(self.batch_size).to(self.device, torch.bool)
        if self.score_kind == "return":
            self.episode_score += reward * live
        elif self.score_kind == "discounted_return":
            self.episode_score += self.episode_discount * reward * live
            self.episode_discount.copy_(
                torch.where(live, self.episode_discount * self.gamma, self.episode_discount)
            )
        else:
            self.episode_score -= live.to(torch.float64)
        ended = done & live
        if bool(ended.any()):
            self._end_episodes(ended)
        return {}

    def _mask(self, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is None:
            return torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        return mask.reshape(self.batch_size).to(self.device, torch.bool)

    def _end_episodes(self, ended: torch.Tensor) -> None:
        self.policy_score += torch.where(ended, self.episode_score, 0.0)
        self.policy_episodes += ended
        self.reset(ended)
        scored = ended & (self.policy_episodes >= self.episodes_per_policy)
        if not bool(scored.any()):
            return
        mean = self.policy_score / self.policy_episodes.clamp_min(1)
        groups = torch.nn.functional.one_hot(self.signs.long() + 1, 3).transpose(1, 2)  # [B,3,N]
        groups = groups * scored.view(-1, 1, 1)
        self.group_sum += groups * mean.view(-1, 1, 1)
        self.group_count += groups.to(torch.int32)
        self.evaluated += scored
        self.policy_score.masked_fill_(scored, 0.0)
        self.policy_episodes.masked_fill_(scored, 0)
        finished = scored & (self.evaluated >= self.t)
        if bool(finished.any()):
            self._step(finished)
        self._draw_signs(scored)
        if self.resample_first_action and self._last_action is not None:
            self._redraw(scored)

    def _step(self, finished: torch.Tensor) -> None:
        step, applied = ks_step(self.group_sum, self.group_count, self.eta, self.empty_zero_group)
        weight = self.policy.weight
        weight += (step * finished.unsqueeze(-1)).view(weight.shape).to(weight.dtype)
        self.iterations += finished & applied
        self.skipped += finished & ~applied
        self.group_sum.masked_fill_(finished.view(-1, 1, 1), 0.0)
        self.group_count.masked_fill_(finished.view(-1, 1, 1), 0)
        self.evaluated.masked_fill_(finished, 0)

    def _redraw(self, rows: torch.Tensor) -> None:
        """Redraw the last action of ``rows`` from their new policies, in place."""
        p = self.policy.probabilities(self._last_phi, self.evaluation_weight())
        noise = torch.rand(p.shape, generator=self.generator, device=self.device, dtype=p.dtype)
        fresh = self.policy.sample(p, noise)
        action = self._last_action
        action.copy_(torch.where(rows.unsqueeze(-1), fresh, action))

    def reset(self, mask: torch.Tensor) -> None:
        """Drop the running episode score of the replicas in ``mask``."""
        mask = self._mask(mask)
        self.episode_score.masked_fill_(mask, 0.0)
        self.episode_discount.masked_fill_(mask, 1.0)

    # -- state --------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        state = {"acts": self._acts}
        if self.generator is not None:
            state["generator"] = self.generator.get_state()
        return state

    def set_extra_state(self, state: dict) -> None:
        self._acts = int(state["acts"])
        if "generator" in state and self.generator is not None:
            self.generator.set_state(state["generator"])

    def extra_repr(self) -> str:
        return (
            f"basis={self.kind}:{self.order}, t={self.t}, eta={self.eta}, epsilon={self.epsilon}, "
            f"episodes_per_policy={self.episodes_per_policy}, score={self.score_kind}"
        )
