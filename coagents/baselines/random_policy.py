"""The uniformly random policy: the reference row of every results table.

``python train.py env=X baseline=random`` runs it through the same trainer,
metrics and evaluation code as any learner, so "better than random" is
measured the same way as the learner's own numbers (docs/stock_tasks.md).

Every replica ``b`` (trial) draws its action uniformly over the action space,
independently at every step, from a ``torch.Generator`` seeded with
``seed + 1`` (the baselines' convention for run-time draws):

- ``Discrete(n, start)``: the index ``U{0, ..., n-1}``, ``[B]`` long (as every
  learner's: :class:`~coagents.vector_env.TorchVectorEnv` adds ``start``);
- ``MultiBinary(shape)``: independent fair bits, ``[B, *shape]`` long;
- ``MultiDiscrete(nvec, start)``: each entry's index ``U{0, ..., nvec-1}``,
  ``[B, *nvec.shape]`` long (``start`` added by the vector env, as above);
- ``Box(low, high)`` (finite bounds only): ``low + (high - low) U[0, 1)``,
  ``[B, *shape]`` in the learner's float dtype; for an integer ``Box``, each
  entry uniform on the integers ``{low, ..., high}``, long.

It learns nothing: ``learn`` returns ``{}`` (no learning signal) and changes
no parameter (there are none).

Greedy mode (a choice; the learner protocol's "most likely action" has no
meaning for a uniform distribution, where every action is most likely, and
"always the first action" would not be a random policy): in ``eval()`` the
policy still draws uniformly, but from its own *evaluation* generator, which
is re-seeded (``seed + EVAL_SEED_OFFSET``) every time the policy enters
greedy mode. So an evaluation measures the random policy itself, every
evaluation round sees the same action sequence (common random numbers, like
the trainer's evaluation env), and evaluation never moves the training
generator: ``train()`` continues the training stream exactly where it was.
``learn`` raises in greedy mode, as for every learner.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces

from coagents.learner import check_batch_size

__all__ = ["RandomPolicy"]

#: the evaluation generator's seed is ``seed + EVAL_SEED_OFFSET`` (never the training one's)
EVAL_SEED_OFFSET = 7_919
#: the discrete action spaces (every other one must be a bounded Box)
DISCRETE = (spaces.Discrete, spaces.MultiBinary, spaces.MultiDiscrete)


class RandomPolicy(torch.nn.Module):
    """Uniform actions over the action space, ``B`` replicas; a learner (coagents.learner).

    Takes no hyperparameters. :meth:`setup` reads the action space; the
    observation is ignored (only its batch size is checked).
    """

    def __init__(self) -> None:
        super().__init__()
        self.batch_size = 0
        self.action_space: spaces.Space | None = None
        self.generator: torch.Generator | None = None
        self.eval_generator: torch.Generator | None = None
        self.seed = 0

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
    ) -> RandomPolicy:
        """Check the action space and allocate the generators; returns the policy.

        Raises:
            TypeError: an action space other than Discrete, MultiBinary,
                MultiDiscrete or Box.
            ValueError: a Box with an infinite bound (no uniform distribution)
                or a bad ``batch_size``.
        """
        check_batch_size(batch_size)
        if isinstance(action_space, spaces.Box):
            if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
                raise ValueError(
                    f"the random policy needs a Box action space with finite bounds, got "
                    f"{action_space}"
                )
        elif not isinstance(action_space, DISCRETE):
            raise TypeError(
                "the random policy supports Discrete, MultiBinary, MultiDiscrete and bounded "
                f"Box action spaces, got {action_space}"
            )
        self.action_space = action_space
        self.batch_size = batch_size
        self.device, self.dtype = torch.device(device), dtype
        self.seed = int(seed)
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.eval_generator = torch.Generator(device=self.device)
        if isinstance(action_space, spaces.Box):
            # (an integer Box's bounds in float64: exact integers up to 2^53, not float32's 2^24)
            integer = np.issubdtype(action_space.dtype, np.integer)
            bounds = dict(dtype=torch.float64 if integer else dtype, device=self.device)
            low = torch.as_tensor(action_space.low, **bounds)
            high = torch.as_tensor(action_space.high, **bounds)
            self.register_buffer("low", low, persistent=False)
            self.register_buffer("width", high - low, persistent=False)
        return self

    # -- the learner protocol ---------------------------------------------------------
    def train(self, mode: bool = True) -> RandomPolicy:
        """Training mode, or (``False``) greedy mode: the evaluation generator restarts."""
        if not mode and self.eval_generator is not None:
            self.eval_generator.manual_seed(self.seed + EVAL_SEED_OFFSET)
        return super().train(mode)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, *, final_obs: torch.Tensor | None = None) -> torch.Tensor:
        """A uniform action per replica (shapes in the module docs); ``obs`` ``[B, ...]``.

        ``final_obs`` is accepted for the learner protocol and not needed.
        """
        if self.generator is None:
            raise RuntimeError("the random policy is not set up; call setup(...) first")
        if obs.shape[0] != self.batch_size:
            raise ValueError(
                f"obs has batch size {obs.shape[0]}, the policy was set up for {self.batch_size}"
            )
        return self._draw(self.generator if self.training else self.eval_generator)

    def _draw(self, generator: torch.Generator) -> torch.Tensor:
        space, B, device = self.action_space, self.batch_size, self.device
        if isinstance(space, spaces.Box):
            if np.issubdtype(space.dtype, np.integer):  # (the integers low..high, each alike)
                return _uniform_index(self.width + 1, B, generator, device) + self.low.long()
            u = torch.rand((B, *space.shape), generator=generator, device=device, dtype=self.dtype)
            return self.low + self.width * u
        if isinstance(space, spaces.Discrete):
            return torch.randint(int(space.n), (B,), generator=generator, device=device)
        if isinstance(space, spaces.MultiBinary):
            shape = tuple(int(d) for d in np.atleast_1d(space.n))
            return torch.randint(2, (B, *shape), generator=generator, device=device)
        return _uniform_index(torch.as_tensor(space.nvec), B, generator, device)

    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None,
        *,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Nothing to learn: returns ``{}`` (raises in greedy mode, as every learner does)."""
        if not self.training:
            raise RuntimeError(
                "the random policy is in greedy (eval) mode; call train() before learn()"
            )
        return {}

    def reset(self, mask: torch.Tensor) -> None:
        """No episodic state."""

    # -- state ------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        """The training generator's state (a checkpoint resumes the same draws)."""
        return {} if self.generator is None else {"generator": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        if "generator" in state and self.generator is not None:
            self.generator.set_state(state["generator"])

    def extra_repr(self) -> str:
        return f"action_space={self.action_space}"


def _uniform_index(n: torch.Tensor, B: int, generator, device) -> torch.Tensor:
    """``[B, *n.shape]`` long: each entry uniform on ``{0, ..., n - 1}`` (its own ``n``)."""
    n = torch.as_tensor(n, dtype=torch.float64, device=device)
    u = torch.rand((B, *n.shape), generator=generator, device=device, dtype=torch.float64)
    # floor(u n) is uniform on {0, ..., n-1}; the clamp guards u n == n in rounding
    return torch.minimum((u * n).floor(), n - 1).long()
