"""The LIDAR room's task hook: what the trainer records for this task (see :mod:`coagents.task`).

The trainer knows no task; :meth:`envs.BatchedLidarRoom.task_hook` (and the
single room's) hands it a :class:`LidarRoomTask`, which adds:

* per-episode columns of ``metrics.jsonl`` (and TensorBoard ``charts/<tag>``):

  - ``speed`` (tag ``commanded_speed``): the mean over the episode's steps of
    the noise-free **commanded** speed ``|action_velocity(a)|`` of the
    executed actuator pattern (walls and noise ignored; the paper's "movement
    speed"), from the env's ``info["speed"]``;
  - ``moved_speed``: the mean over the episode's steps of the speed the agent
    **moved**, ``|p' - p| / dt`` (velocity noise and walls included), from
    ``info["moved_speed"]``;
  - ``straight_steps`` (tag ``straight_line_steps``): the steps an agent
    moving straight at the maximum speed 3.98 would need from the episode's
    start, ``ceil((|p0 - (5, 5)| - 1) / 0.398)``;

* ``goal = True``: episode lengths are "steps to goal";
* for a network with a motor-primitive node (``logger.primitives_node``, a
  Bernoulli population of ``P x 50`` units): the **expected** speed of every
  primitive (``coagents/primitives/expected_speed/<PP>`` scalars, the mean
  over trials, and a histogram over trials and primitives), a Figure-3 style
  picture of trial 0's primitives (``images/motor_primitives``, both speeds
  labelled), and in ``summary.json`` ``primitive_speeds`` ``[B][P]``
  (expected), ``primitive_thresholded_speeds`` ``[B][P]`` and
  ``primitive_speed_mean`` (the unweighted mean of the expected speeds over
  primitives and trials);
* ``images/environment``: room 0's frame with a legend (with
  ``render_mode="rgb_array"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from envs.room_config import DT, GOAL, GOAL_RADIUS, RoomConfig

#: the maximum speed of any actuator pattern, both tasks (docs/envs.md, section 2)
MAX_SPEED = 3.98
#: a straight line at the maximum speed: the length of one step
MAX_STEP_LENGTH = MAX_SPEED * DT
#: Monte Carlo draws per primitive for its expected speed, and their fixed seed
SPEED_SAMPLES, SPEED_SEED = 256, 12345


#: the goal as a tensor, by (device, dtype): made once (this runs at every episode end)
_GOALS: dict[tuple[torch.device, torch.dtype], torch.Tensor] = {}


def straight_line_steps(positions: torch.Tensor) -> torch.Tensor:
    """``ceil((|p - (5, 5)| - 1) / 0.398)`` for positions ``[N, 2]``: float64 ``[N]``."""
    key = (positions.device, positions.dtype)
    goal = _GOALS.get(key)
    if goal is None:
        goal = _GOALS[key] = torch.tensor(GOAL, device=positions.device, dtype=positions.dtype)
    distance = torch.linalg.vector_norm(positions - goal, dim=-1).double()
    return distance.sub_(GOAL_RADIUS).div_(MAX_STEP_LENGTH).ceil_()


def expected_primitive_speeds(velocity, probabilities: torch.Tensor) -> torch.Tensor:
    """Expected noise-free speed of Bernoulli primitives, by Monte Carlo with a fixed seed.

    Args:
        velocity: the room's ``action_velocity`` (patterns ``[..., 50]`` ->
            velocities ``[..., 2]``).
        probabilities: firing probabilities ``[..., 50]``.

    Returns:
        ``[...]``: the mean speed over ``SPEED_SAMPLES`` draws of each primitive.
    """
    g = torch.Generator(device=probabilities.device).manual_seed(SPEED_SEED)
    shape = (SPEED_SAMPLES, *probabilities.shape)
    draws = torch.rand(shape, generator=g, device=probabilities.device) < probabilities
    return velocity(draws).norm(dim=-1).mean(0)


class LidarRoomTask:
    """The trainer's task hook for :class:`envs.BatchedLidarRoom` / :class:`envs.LidarRoomEnv`."""

    name = "lidar_room"
    goal = True
    metrics = {
        "speed": {
            "reduce": "mean",
            "tag": "commanded_speed",
            "label": "commanded speed (noise-free)",
        },
        "moved_speed": {"reduce": "mean", "tag": "moved_speed", "label": "speed moved |Δp|/Δt"},
        "straight_steps": {
            "reduce": "start",
            "tag": "straight_line_steps",
            "label": "straight-line steps at 3.98",
        },
    }

    # -- the rooms behind the trainer's env ----------------------------------------------
    @staticmethod
    def _raw(env):
        return getattr(env, "unwrapped", env)

    def _positions(self, env) -> torch.Tensor:
        raw = self._raw(env)
        if hasattr(raw, "positions"):
            return torch.as_tensor(raw.positions)
        return torch.as_tensor(np.stack([e.unwrapped.positions for e in raw.envs]))

    def _room(self, env):
        """An object with the room's ``config`` and a torch ``action_velocity``."""
        raw = self._raw(env)
        batched = isinstance(getattr(raw, "device", None), torch.device)
        if batched and hasattr(raw, "action_velocity"):
            return raw  # the batched rooms: a torch action_velocity
        from envs.batched_room import BatchedLidarRoom

        single = raw.envs[0].unwrapped if hasattr(raw, "envs") else raw
        config: RoomConfig = single.config
        return BatchedLidarRoom(1, modified=config.modified)

    def _primitives(self, ctx):
        nodes = getattr(ctx.learner, "nodes", None) or {}
        name = ctx.primitives_node
        node = nodes[name] if name is not None and name in nodes else None
        return node if node is not None and hasattr(node, "probabilities") else None

    def _primitive_probabilities(self, ctx) -> torch.Tensor | None:
        node = self._primitives(ctx)
        if node is None:
            return None
        probs = node.probabilities()
        if probs.shape[-1] != 50:
            return None
        return probs.reshape(probs.shape[0], -1, 50)  # [B, P, 50]

    # -- the hook ---------------------------------------------------------------------------
    def episode_start(self, ctx) -> dict[str, torch.Tensor]:
        env = ctx.env
        device = getattr(env, "device", None)
        steps = straight_line_steps(self._positions(env))
        return {"straight_steps": steps if device is None else steps.to(device)}

    def expected_speeds(self, ctx) -> torch.Tensor | None:
        """``[B, P]`` expected speeds of the primitives (``None``: no primitive node)."""
        probs = self._primitive_probabilities(ctx)
        if probs is None:
            return None
        return expected_primitive_speeds(self._room(ctx.env).action_velocity, probs)

    def histograms(self, ctx) -> dict[str, torch.Tensor]:
        speeds = self.expected_speeds(ctx)
        return {} if speeds is None else {"coagents/primitives/expected_speed": speeds}

    def scalars(self, ctx) -> dict[str, float]:
        speeds = self.expected_speeds(ctx)
        if speeds is None:
            return {}
        width = max(2, len(str(speeds.shape[1])))
        return {
            f"coagents/primitives/expected_speed/{i + 1:0{width}d}": value
            for i, value in enumerate(speeds.mean(0).tolist())
        }

    def images(self, ctx) -> dict[str, Any]:
        from envs.figures import environment_figure, primitive_figure

        out: dict[str, Any] = {}
        probs = self._primitive_probabilities(ctx)
        modified = bool(self._room(ctx.env).config.modified)
        if probs is not None:
            expected = self.expected_speeds(ctx)[0].cpu().numpy()
            out["motor_primitives"] = primitive_figure(
                probs[0].cpu().numpy(),
                modified=modified,
                expected=expected,
                title=f"motor primitives of trial 0, step {ctx.step}",
            )
        render = getattr(ctx.env, "render", None)
        raw = self._raw(ctx.env)
        if render is not None and getattr(raw, "render_mode", None) == "rgb_array":
            frame = render(0)
            if frame is not None:
                out["environment"] = environment_figure(
                    frame, modified=modified, title=f"room 0, step {ctx.step}"
                )
        return out

    def summary(self, ctx) -> dict[str, Any]:
        probs = self._primitive_probabilities(ctx)
        if probs is None:
            return {}
        from envs.figures import thresholded_speeds

        modified = bool(self._room(ctx.env).config.modified)
        expected = self.expected_speeds(ctx)
        return {
            "primitive_speeds": expected.tolist(),
            "primitive_thresholded_speeds": [
                thresholded_speeds(p, modified).tolist() for p in probs.cpu().numpy()
            ],
            "primitive_speed_mean": float(expected.mean()),
        }
