"""The Natural Actor-Critic with LSTD-Q(lambda) (Peters & Schaal 2008), batched over replicas.

Per replica, with a Bernoulli-logistic policy over state features ``phi``
(:mod:`coagents.baselines.policy`; ``U m`` parameters) and ``D = m + U m``:

    phi_hat_t   = [phi(s_t); grad_theta log pi(a_t | s_t)]     compatible features
    phi_tilde_t = [phi(s_t+1); 0]       (0 if s_t+1 is terminal; phi(s_final),
                                         the episode's last state, if truncated)
    z  <- gamma lambda z + phi_hat_t                            (trace="gamma_lambda")
    A  <- A + z (phi_hat_t - gamma phi_tilde_t)^T
    b  <- b + z r_t
    z  <- 0 at episode ends, terminated or truncated (after the step's update)
    [v; w] = argmin ||A x - b||^2 + mu ||x||^2                  (see lstdq_solve)
    on a policy update:  theta <- theta + alpha w;  z, A, b <- beta (z, A, b)

``v`` (``m``) are the state-value weights, ``w`` (``U m``) the advantage
weights of the compatible approximation, which are the natural gradient.
With the identity basis (20 LIDAR readings + bias) and 50 actuators, ``D =
21 + 50 x 21 = 1071``: the paper's 1071 x 1071 system.

Choices (docs/baselines.md has the reasoning):

- ``trace="gamma_lambda"`` (default) decays the trace by ``gamma lambda``, the
  LSTD(lambda) of Boyan (2002) whose fixed point is the discounted
  lambda-return's; ``trace="lambda"`` is the update as Peters & Schaal print it
  (``z <- lambda z + phi_hat``).
- policy updates every ``update_every`` steps of each replica (the paper's
  ``epsilon``; ``update="every"``, the default), or, with ``update="angle"``,
  when the angle between consecutive estimates of ``w`` (computed every
  ``angle_check_every`` steps) is at most ``angle_threshold`` degrees.
- ``beta`` is the fraction of the statistics *kept* after an update
  (``beta = 0``: start afresh), as in Peters & Schaal.
- A is accumulated in blocks: the step's rank-one terms wait in a buffer of
  ``flush_every`` rows and enter ``A`` as one batched matrix product (the same
  sums, about 20x faster on a CPU than a rank-one update per step); the buffer
  is in ``state_dict``, so resuming is exact.
- the solve is Tikhonov-regularised least squares in float64 (never NaN,
  never an exception on a singular ``A``; ``ridge=0`` uses the
  pseudo-inverse).

``learn`` returns ``{"td": r + gamma v.phi(s') - v.phi(s) - w.psi(s, a)}``
with the latest critic solution (0 before the first solve): the trainer logs
it as ``td_abs/td``.

Time limits: ``act(obs, final_obs=...)`` on a step where some replica was
truncated keeps ``phi(final_obs)`` for the next ``learn``, which uses it as
``phi(s_t+1)`` for the truncated replicas. Greedy mode (``eval()``): the
policy's likelier actions (1 where ``p > 1/2``), no draws, no state changed;
``learn`` raises.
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

TRACES = ("gamma_lambda", "lambda")
UPDATES = ("every", "angle")


def lstdq_solve(A: torch.Tensor, b: torch.Tensor, ridge: float = 1e-6) -> torch.Tensor:
    """A numerically safe solution of ``A x = b``; ``A`` ``[..., D, D]``, ``b`` ``[..., D]``.

    ``ridge > 0``: ``x = argmin ||A x - b||^2 + mu ||x||^2`` with ``mu = ridge *
    trace(A^T A) / D`` (scale-free), by a Cholesky factorisation of ``A^T A +
    mu I`` in float64; ``ridge = 0``: the minimum-norm least-squares solution
    (pseudo-inverse). A batch entry that is all zero, not finite, or whose
    factorisation fails gets the pseudo-inverse solution, and 0 if that is not
    finite either. Returns ``x`` in ``A``'s dtype.
    """
    if ridge < 0:
        raise ValueError(f"ridge must be >= 0, got {ridge}")
    A64, b64 = A.to(torch.float64), b.to(torch.float64)
    finite = torch.isfinite(A64).flatten(-2).all(-1) & torch.isfinite(b64).all(-1)
    A64 = torch.where(finite[..., None, None], A64, 0.0)
    b64 = torch.where(finite[..., None], b64, 0.0)
    D = A64.shape[-1]
    if ridge == 0:
        x = (torch.linalg.pinv(A64) @ b64.unsqueeze(-1)).squeeze(-1)
    else:
        At = A64.transpose(-1, -2)
        gram = At @ A64
        scale = gram.diagonal(dim1=-2, dim2=-1).sum(-1) / D
        empty = scale <= 0
        mu = torch.where(empty, 1.0, ridge * scale)
        eye = torch.eye(D, dtype=torch.float64, device=A.device)
        L, info = torch.linalg.cholesky_ex(gram + mu[..., None, None] * eye)
        x = torch.cholesky_solve((At @ b64.unsqueeze(-1)), L).squeeze(-1)
        bad = (info != 0) | ~torch.isfinite(x).all(-1)
        if bool(bad.any()):
            fallback = (torch.linalg.pinv(A64[bad]) @ b64[bad].unsqueeze(-1)).squeeze(-1)
            x[bad] = fallback
        x = torch.where(empty[..., None], 0.0, x)
    x = torch.where(torch.isfinite(x).all(-1, keepdim=True) & finite[..., None], x, 0.0)
    return x.to(A.dtype)


class NaturalActorCritic(torch.nn.Module):
    """NAC with LSTD-Q(lambda) over Bernoulli-logistic actuators; a learner (coagents.learner).

    Args:
        basis: ``"identity"`` (with a bias; the paper's), ``"fourier"`` or
            ``"polynomial"`` (uncoupled), optionally ``"fourier:2"``.
        order: the basis order (unless given in ``basis``).
        alpha: the policy step size (``theta <- theta + alpha w``).
        beta: the fraction of ``z, A, b`` kept after a policy update.
        lam, gamma: the trace decay and the discount.
        update: ``"every"`` (every ``update_every`` steps) or ``"angle"``.
        update_every: steps between policy updates (the paper's epsilon).
        angle_threshold: degrees; ``update="angle"`` updates when the angle
            between consecutive ``w`` estimates is at most this.
        angle_check_every: steps between ``w`` estimates for the angle test.
        trace: ``"gamma_lambda"`` or ``"lambda"``.
        ridge: relative Tikhonov regularisation of the solve (0: pseudo-inverse).
        flush_every: rank-one terms of ``A`` buffered before a block update.
        stats_dtype: ``"float32"`` or ``"float64"`` for ``z, A, b`` (None: the
            learner's dtype).
        obs_low, obs_high: basis bounds for unbounded observation spaces.
        out_of_bounds: ``"clip"`` or ``"raise"``.
    """

    def __init__(
        self,
        *,
        basis: str = "identity",
        order: int = 1,
        alpha: float = 0.1,
        beta: float = 0.9,
        lam: float = 0.5,
        gamma: float = 0.99,
        update: str = "every",
        update_every: int = 10_000,
        angle_threshold: float = 5.0,
        angle_check_every: int = 1_000,
        trace: str = "gamma_lambda",
        ridge: float = 1e-6,
        flush_every: int = 64,
        stats_dtype: str | None = None,
        obs_low=None,
        obs_high=None,
        out_of_bounds: str = "clip",
    ) -> None:
        super().__init__()
        self.kind, self.order = parse_basis(basis, order)
        if not float(alpha) > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}")
        for name, value in (("beta", beta), ("lam", lam), ("gamma", gamma)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        if update not in UPDATES:
            raise ValueError(f"update must be one of {UPDATES}, got {update!r}")
        if trace not in TRACES:
            raise ValueError(f"trace must be one of {TRACES}, got {trace!r}")
        for name, value in (
            ("update_every", update_every),
            ("angle_check_every", angle_check_every),
            ("flush_every", flush_every),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not 0.0 <= float(angle_threshold) <= 180.0:
            raise ValueError(f"angle_threshold must be in [0, 180] degrees, got {angle_threshold}")
        if not float(ridge) >= 0:
            raise ValueError(f"ridge must be >= 0, got {ridge!r}")
        if stats_dtype not in (None, "float32", "float64"):
            raise ValueError(f"stats_dtype must be 'float32', 'float64' or null, got {stats_dtype}")
        self.alpha, self.beta, self.lam, self.gamma = (
            float(alpha),
            float(beta),
            float(lam),
            float(gamma),
        )
        self.update, self.update_every = update, update_every
        self.angle_threshold, self.angle_check_every = float(angle_threshold), angle_check_every
        self.trace, self.ridge, self.flush_every = trace, float(ridge), flush_every
        self.stats_dtype_name = stats_dtype
        self.decay = self.gamma * self.lam if trace == "gamma_lambda" else self.lam
        self.obs_low, self.obs_high, self.out_of_bounds = obs_low, obs_high, out_of_bounds
        self.batch_size = 0
        self.generator: torch.Generator | None = None
        self.nodes = torch.nn.ModuleDict()
        self._acts = 0
        self._phi_final: torch.Tensor | None = None  # phi(final_obs) for the next learn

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
    ) -> NaturalActorCritic:
        """Allocate everything for ``batch_size`` replicas; run-time draws use ``seed + 1``."""
        check_batch_size(batch_size)
        _, n_units, self.discrete = check_spaces(observation_space, action_space, "NAC")
        device = torch.device(device)
        basis = make_basis(
            self.kind, self.order, observation_space, self.obs_low, self.obs_high,
            self.out_of_bounds,
        )  # fmt: skip
        B = self.batch_size = batch_size
        self.device, self.dtype = device, dtype
        self.nodes["policy"] = BernoulliLogisticPolicy(basis, n_units, B, device, dtype)
        m, U = basis.n_features, n_units
        self.n_state_features, self.n_units = m, U
        D = self.n_stats = m + U * m
        sd = dtype if self.stats_dtype_name is None else getattr(torch, self.stats_dtype_name)
        self.stats_dtype = sd
        K = self.flush_every
        self.generator = torch.Generator(device=device).manual_seed(int(seed) + 1)
        real = dict(device=device, dtype=dtype)
        stat = dict(device=device, dtype=sd)
        longs = dict(device=device, dtype=torch.long)
        # the transition in progress: (phi, a, p) at s_t (prev) and s_t+1 (cur)
        for when in ("prev", "cur"):
            self.register_buffer(f"phi_{when}", torch.zeros(B, m, **real))
            self.register_buffer(f"action_{when}", torch.zeros(B, U, **longs))
            self.register_buffer(f"p_{when}", torch.full((B, U), 0.5, **real))
        self.register_buffer("z", torch.zeros(B, D, **stat))
        self.register_buffer("A", torch.zeros(B, D, D, **stat))
        self.register_buffer("b", torch.zeros(B, D, **stat))
        self.register_buffer("pending_z", torch.zeros(B, K, D, **stat))
        self.register_buffer("pending_d", torch.zeros(B, K, D, **stat))
        self.register_buffer("pending", torch.zeros((), **longs))
        self.register_buffer("v", torch.zeros(B, m, **real))  # the latest critic solution
        self.register_buffer("w", torch.zeros(B, U * m, **real))
        self.register_buffer("w_check", torch.zeros(B, U * m, **real))  # angle test
        self.register_buffer("has_check", torch.zeros(B, device=device, dtype=torch.bool))
        self.register_buffer("steps_since_update", torch.zeros(B, **longs))
        self.register_buffer("updates", torch.zeros(B, **longs))
        # degrees between the last two estimates (update="angle"); -1: none yet (not NaN:
        # the trainer reads a non-finite state tensor as divergence)
        self.register_buffer("last_angle", torch.full((B,), -1.0, **real))
        self._acts = 0
        return self

    @property
    def policy(self) -> BernoulliLogisticPolicy:
        return self.nodes["policy"]

    def _check_setup(self) -> None:
        if self.generator is None:
            raise RuntimeError("the learner is not set up; call setup(...) first")

    # -- the learner protocol ---------------------------------------------------------
    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        *,
        final_obs: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Sample ``pi(. | obs)``: 0/1 long ``[B, U]``; ``noise``: optional uniforms ``[B, U]``.

        ``final_obs`` ``[B, d]``: on a step where some replica was truncated,
        the last observations of the ended episodes (kept for ``learn``).
        """
        self._check_setup()
        if not self.training:
            phi = self.policy.features(obs)
            return (torch.bmm(self.policy.weight, phi.unsqueeze(-1)).squeeze(-1) > 0).long()
        if final_obs is not None:
            self._phi_final = self.policy.features(final_obs)
        phi = self.policy.features(obs)
        p = self.policy.probabilities(phi)
        if noise is None:
            noise = torch.rand(p.shape, generator=self.generator, device=self.device, dtype=p.dtype)
        action = self.policy.sample(p, noise)
        self.phi_prev.copy_(self.phi_cur)
        self.action_prev.copy_(self.action_cur)
        self.p_prev.copy_(self.p_cur)
        self.phi_cur.copy_(phi)
        self.action_cur.copy_(action)
        self.p_cur.copy_(p)
        self._acts += 1
        return action

    def compatible_features(self) -> torch.Tensor:
        """``phi_hat`` ``[B, D]`` of the transition in progress: ``[phi(s); (a - p) phi(s)]``."""
        psi = self.policy.score(self.action_prev, self.p_prev, self.phi_prev)
        return torch.cat((self.phi_prev, psi.flatten(1)), -1)

    @torch.no_grad()
    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None,
        *,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Add the transition to ``z, A, b``; update the policy where it is due.

        ``terminated``: no successor state; ``truncated`` (``None``: none): the
        successor is the final observation given to the latest ``act``.
        """
        self._check_setup()
        if not self.training:
            raise RuntimeError("NAC is in greedy (eval) mode; call train() before learn()")
        if self._acts < 2:
            raise RuntimeError(
                "learn() needs a transition: call act() on the first observation and again on "
                "the next one before learning"
            )
        B, m, sd = self.batch_size, self.n_state_features, self.stats_dtype
        live = self._mask(mask)
        reward = reward.reshape(B).to(self.device, self.dtype)
        terminated = terminated.reshape(B).to(self.device, torch.bool)
        phi_final, self._phi_final = self._phi_final, None
        next_phi = self.phi_cur
        done = terminated
        if truncated is not None:
            truncated = truncated.reshape(B).to(self.device, torch.bool)
            if phi_final is not None:
                next_phi = torch.where(truncated.unsqueeze(-1), phi_final, next_phi)
            elif bool(truncated.any()):
                raise RuntimeError(
                    f"NAC: replicas {truncated.nonzero().flatten().tolist()} were truncated, but "
                    "the latest act() got no final_obs to bootstrap from; call "
                    "act(obs, final_obs=info['final_obs']) on steps with a truncation"
                )
            done = terminated | truncated
        phi_hat = self.compatible_features()
        next_phi = next_phi * (~terminated).unsqueeze(-1)
        # the TD error of the latest critic: r + gamma V(s') - Q(s, a)
        q = (phi_hat[:, :m] * self.v).sum(-1) + (phi_hat[:, m:] * self.w).sum(-1)
        td = reward + self.gamma * (next_phi * self.v).sum(-1) - q
        phi_hat = phi_hat.to(sd)
        diff = phi_hat.clone()
        diff[:, :m] -= self.gamma * next_phi.to(sd)
        live_col = live.unsqueeze(-1)
        self.z.copy_(torch.where(live_col, self.decay * self.z + phi_hat, self.z))
        k = int(self.pending)
        self.pending_z[:, k] = self.z * live_col
        self.pending_d[:, k] = diff
        self.pending += 1
        self.b += self.z * (reward.to(sd) * live).unsqueeze(-1)
        self.z.masked_fill_((done & live).unsqueeze(-1), 0.0)
        if k + 1 == self.flush_every:
            self.flush()
        self.steps_since_update += live
        if self.update == "every":
            due = live & (self.steps_since_update >= self.update_every)
            if bool(due.any()):
                self._improve(due, self._solve(due))
        else:
            check = live & (self.steps_since_update % self.angle_check_every == 0)
            if bool(check.any()):
                self._angle_test(check)
        return {"td": td * live}

    def _mask(self, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is None:
            return torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        return mask.reshape(self.batch_size).to(self.device, torch.bool)

    def flush(self) -> None:
        """Add the buffered rank-one terms to ``A`` (one batched matrix product)."""
        k = int(self.pending)
        if k:
            self.A.baddbmm_(self.pending_z[:, :k].transpose(1, 2), self.pending_d[:, :k])
            self.pending.zero_()

    def _solve(self, rows: torch.Tensor) -> torch.Tensor:
        """Solve the systems of ``rows``; stores their ``v, w``; returns ``w`` ``[R, U m]``."""
        self.flush()
        x = lstdq_solve(self.A[rows], self.b[rows], self.ridge).to(self.dtype)
        m = self.n_state_features
        self.v[rows] = x[:, :m]
        self.w[rows] = x[:, m:]
        return x[:, m:]

    def natural_gradient(self) -> torch.Tensor:
        """The current estimate ``w`` ``[B, U, m]`` of every replica (a solve; no policy change)."""
        rows = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        return self._solve(rows).view(self.policy.weight.shape)

    def _improve(self, rows: torch.Tensor, w: torch.Tensor) -> None:
        weight = self.policy.weight
        weight[rows] += self.alpha * w.view(-1, *weight.shape[1:])
        keep = self.beta
        self.z[rows] *= keep
        self.A[rows] *= keep
        self.b[rows] *= keep
        self.steps_since_update.masked_fill_(rows, 0)
        self.updates += rows
        self.has_check.masked_fill_(rows, False)

    def _angle_test(self, rows: torch.Tensor) -> None:
        w = self._solve(rows)
        previous, had = self.w_check[rows], self.has_check[rows]
        cos = torch.nn.functional.cosine_similarity(w, previous, dim=-1, eps=1e-30)
        angle = torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))
        angle = torch.where(had & torch.isfinite(angle), angle, -1.0)
        self.last_angle[rows] = angle
        self.w_check[rows] = w
        self.has_check[rows] = True
        go = had & (angle >= 0) & (angle <= self.angle_threshold) & (w.abs().sum(-1) > 0)
        if bool(go.any()):
            index = rows.nonzero().flatten()[go]
            selected = torch.zeros_like(rows)
            selected[index] = True
            self._improve(selected, w[go])

    def reset(self, mask: torch.Tensor) -> None:
        """Clear the eligibility traces of the replicas in ``mask``."""
        self.z.masked_fill_(self._mask(mask).unsqueeze(-1), 0.0)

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
            f"basis={self.kind}:{self.order}, alpha={self.alpha}, beta={self.beta}, "
            f"lam={self.lam}, gamma={self.gamma}, trace={self.trace}, update={self.update}, "
            f"update_every={self.update_every}"
        )
