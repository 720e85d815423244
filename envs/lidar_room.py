"""One LIDAR room as a Gymnasium environment, in plain Python and numpy.

:class:`LidarRoomEnv` is the reference implementation of the paper's case-study
domain (rules in :mod:`envs.dynamics`, parameters in :mod:`envs.room_config`,
choices argued in ``docs/envs.md``):

* observation: float32 ``[20]``, the LIDAR distances from the agent to the
  walls, in ``Box(0, sqrt(200), (20,), float32)``;
* action: ``MultiBinary(50)``, which actuators are on; any 0/1 array of shape
  ``[50]`` (bool, integer or floating) is accepted, anything else raises;
* reward: ``1`` on reaching the goal plus the shaping ``gamma*Phi(s') - Phi(s)``;
* ``terminated`` when the agent is within distance 1 of ``(5, 5)``;
  ``truncated`` is always ``False`` (no time limit unless one is asked of
  ``gymnasium.make``); ``info`` holds the step's noise-free commanded speed
  ``"speed"`` and the speed the agent moved, ``"moved_speed"`` (``|p' - p| /
  dt``, noise and walls included), as floats (the reset's ``info`` is empty).

Beyond the Gymnasium API it offers what a trainer and the tests need:
:meth:`~LidarRoomEnv.transition` (the deterministic step given a noise scale),
:meth:`~LidarRoomEnv.action_velocity` (noise-free commanded velocity),
:meth:`~LidarRoomEnv.get_state` / :meth:`~LidarRoomEnv.set_state` (exact
checkpoints) and :attr:`~LidarRoomEnv.positions`.

The step is written for speed (tens of thousands of steps per second): the
position is two Python floats, the noise one ``Generator.random()`` call, and
the numpy work four small calls (decode, rule, matrix product, LIDAR).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.actions import active_from_numpy
from envs.dynamics import (
    check_positions,
    clip_to_room,
    commanded_velocity,
    effective_actuators,
    in_goal,
    lidar,
    potential,
    shaping_reward,
    step_displacement_matrix,
)
from envs.render import render_frame
from envs.room_config import DT, MAX_LIDAR, N_ACTUATORS, N_RAYS, ROOM_SIZE, RoomConfig

RENDER_MODES = ("rgb_array",)
STATE_KEYS = ("positions", "rng_state", "episode_steps", "needs_reset")


class LidarRoomEnv(gym.Env[np.ndarray, np.ndarray]):
    """The 10x10 LIDAR room of Thomas & Barto (2011), one room, numpy.

    Args:
        modified: the paper's modified task (an actuator acts only if both
            ring neighbours are off, at speed 1/2).
        noise: relative velocity noise in ``[0, 1)``; ``0.1`` is the paper's
            "up to 10%", ``0.0`` turns it off.
        noise_mode: ``"global"`` (one factor per step on the whole velocity)
            or ``"actuator"`` (one factor per actuator).
        shaping_scale: ``c >= 0`` of ``Phi(p) = -c |p - shaping_point|^2``.
        gamma: discount in ``(0, 1]`` of the shaping reward.
        shaping_point: the point ``q`` of the potential, ``(3, 6)`` in the paper.
        terminal_potential: ``"zero"`` (``Phi(terminal) := 0``) or ``"state"``.
        render_mode: ``None`` or ``"rgb_array"``.

    Raises:
        ValueError: for an invalid argument, naming it.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        *,
        modified: bool = False,
        noise: float = 0.1,
        noise_mode: str = "global",
        shaping_scale: float = 0.01,
        gamma: float = 0.99,
        shaping_point: tuple[float, float] = (3.0, 6.0),
        terminal_potential: str = "zero",
        render_mode: str | None = None,
    ) -> None:
        self.config = RoomConfig(
            modified=modified,
            noise=noise,
            noise_mode=noise_mode,
            shaping_scale=shaping_scale,
            gamma=gamma,
            shaping_point=shaping_point,
            terminal_potential=terminal_potential,
        )
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0.0, MAX_LIDAR, (N_RAYS,), np.float32)
        self.action_space = spaces.MultiBinary(N_ACTUATORS)

        cfg = self.config
        self._displacement = step_displacement_matrix(cfg)  # [50, 2]
        self._modified = cfg.modified
        self._noise_low = cfg.noise_bounds[0]
        self._noise_width = 2.0 * cfg.noise
        self._noisy = cfg.noise > 0.0
        self._per_actuator = cfg.noise_mode == "actuator"

        self._x = float("nan")
        self._y = float("nan")
        self._phi = float("nan")  # Phi of the current position, cached
        self._episode_steps = 0
        self._needs_reset = True
        self._last_active: np.ndarray | None = None

    # ------------------------------------------------------------------ gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at a uniformly random position outside the goal.

        Args:
            seed: seeds the environment's numpy generator (same seed, same
                start and, given the same actions, the same trajectory).
            options: no options are defined; must be ``None`` or empty.

        Returns:
            ``(obs, {})`` with ``obs`` float32 ``[20]``.
        """
        super().reset(seed=seed)
        if options:
            raise ValueError(f"LidarRoomEnv.reset takes no options, got {options!r}")
        x, y = self._sample_start()
        self._place(x, y)
        self._episode_steps = 0
        self._needs_reset = False
        self._last_active = None
        return lidar(x, y), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one actuator pattern for one time step.

        Args:
            action: 0/1 array ``[50]`` (bool, integer or floating dtype).

        Returns:
            ``(obs, reward, terminated, truncated, info)``: float32 ``[20]``,
            ``float``, ``bool``, ``False``, ``{"speed": float, "moved_speed": float}``.

        Raises:
            RuntimeError: before :meth:`reset` or after the episode terminated.
            TypeError, ValueError: for an invalid action.
        """
        if self._needs_reset:
            raise RuntimeError("LidarRoomEnv.step called before reset() or after termination")
        active = active_from_numpy(action)
        if not self._noisy:
            scale = 1.0
        elif self._per_actuator:
            scale = self._noise_low + self._noise_width * self.np_random.random(N_ACTUATORS)
        else:
            scale = self._noise_low + self._noise_width * self.np_random.random()
        x0, y0 = self._x, self._y
        x, y, obs, reward, terminated, phi, speed = self._advance(x0, y0, self._phi, active, scale)
        self._x, self._y, self._phi = x, y, phi
        self._episode_steps += 1
        self._needs_reset = terminated
        self._last_active = active
        info = {"speed": speed, "moved_speed": math.hypot(x - x0, y - y0) / DT}
        return obs, reward, terminated, False, info

    def task_hook(self):
        """The trainer's task hook for this room (see :mod:`coagents.task`)."""
        from envs.task import LidarRoomTask

        return LidarRoomTask()

    def render(self) -> np.ndarray | None:
        """The current frame, uint8 ``[400, 400, 3]`` (``render_mode="rgb_array"``).

        Draws the room, goal disc, shaping point, the agent with its 20 LIDAR
        rays and its actuators (the last action's: orange when acting, pale
        when on but suppressed by the modified rule, grey when off). Without a
        render mode it warns and returns ``None``, as Gymnasium environments do.
        """
        if self.render_mode is None:
            gym.logger.warn(
                "LidarRoomEnv.render() called without a render mode; "
                'create the environment with render_mode="rgb_array"'
            )
            return None
        self._require_position()
        return render_frame((self._x, self._y), self.config, self._last_active)

    # --------------------------------------------------------------- dynamics

    def transition(
        self, position: object, action: object, scale: float | np.ndarray = 1.0
    ) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """The deterministic step from ``position`` under ``action`` and noise ``scale``.

        Pure: the environment's state and generator are untouched. :meth:`step`
        is exactly this with ``scale`` drawn from the noise distribution.

        Args:
            position: ``(x, y)`` in the room.
            action: 0/1 array ``[50]``.
            scale: the velocity scale factor(s): a number (multiplies the
                whole velocity, ``noise_mode="global"``) or an array ``[50]``
                (one factor per actuator, ``noise_mode="actuator"``). Either is
                accepted in both modes; ``1.0`` is the noise-free step.

        Returns:
            ``(next_position, obs, reward, terminated)``: float64 ``[2]``,
            float32 ``[20]``, ``float``, ``bool``.
        """
        position = check_positions(position, "position")
        if position.shape != (2,):
            raise ValueError(f"position must have shape (2,), got {position.shape}")
        x, y = position.tolist()
        active = active_from_numpy(action)
        if np.ndim(scale) == 0:
            scale = float(scale)
            if not np.isfinite(scale):
                raise ValueError(f"scale must be finite, got {scale}")
        else:
            scale = np.asarray(scale, dtype=np.float64)
            if scale.shape != (N_ACTUATORS,) or not np.isfinite(scale).all():
                raise ValueError(
                    f"scale must be a number or a finite array of shape ({N_ACTUATORS},), "
                    f"got shape {scale.shape}"
                )
        phi = potential(x, y, self.config)
        x, y, obs, reward, terminated, _, _ = self._advance(x, y, phi, active, scale)
        return np.array([x, y]), obs, reward, terminated

    def _advance(
        self, x: float, y: float, phi: float, active: np.ndarray, scale: float | np.ndarray
    ) -> tuple[float, float, np.ndarray, float, bool, float, float]:
        """One step of the rules from ``(x, y)`` (potential ``phi``): the shared hot path.

        Returns ``(x', y', obs, reward, terminated, phi', commanded speed)``,
        the last the noise-free ``|action_velocity(active)|``.
        """
        acting = effective_actuators(active, self._modified)
        dx0, dy0 = (acting @ self._displacement).tolist()  # noise-free
        if type(scale) is float:
            dx, dy = dx0 * scale, dy0 * scale
        else:
            dx, dy = ((acting * scale) @ self._displacement).tolist()
        x, y = clip_to_room(x + dx, y + dy)
        terminated = in_goal(x, y)
        phi_next = potential(x, y, self.config)
        reward = float(terminated) + shaping_reward(phi, phi_next, terminated, self.config)
        speed = math.hypot(dx0, dy0) / DT
        return x, y, lidar(x, y), reward, terminated, phi_next, speed

    def action_velocity(self, actions: object) -> np.ndarray:
        """Noise-free commanded velocity of actuator patterns, after the modified-task rule.

        Args:
            actions: 0/1 array ``[..., 50]``.

        Returns:
            float64 array ``[..., 2]``; its norm is the "movement speed".
        """
        return commanded_velocity(
            active_from_numpy(actions, batched=True, name="actions"), self.config
        )

    # ------------------------------------------------------------------ state

    @property
    def positions(self) -> np.ndarray:
        """The agent's position ``(x, y)``: float64 ``[2]`` (a copy)."""
        self._require_position()
        return np.array([self._x, self._y])

    @property
    def episode_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._episode_steps

    def get_state(self) -> dict[str, Any]:
        """Everything needed to resume exactly: a dict with keys

        * ``"positions"``: float64 ``[2]``, the agent's ``(x, y)``;
        * ``"rng_state"``: the numpy generator's ``bit_generator.state`` dict;
        * ``"episode_steps"``: ``int``, steps taken in the current episode;
        * ``"needs_reset"``: ``bool``, whether the episode has terminated.
        """
        self._require_position()
        return {
            "positions": np.array([self._x, self._y]),
            "rng_state": self.np_random.bit_generator.state,
            "episode_steps": self._episode_steps,
            "needs_reset": self._needs_reset,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore (part of) a state from :meth:`get_state`.

        Any subset of the keys may be given; the rest is kept. Setting
        ``"positions"`` without ``"needs_reset"`` places the agent for a
        running episode (``needs_reset = False``), so a test can set a
        position and step from it without calling :meth:`reset`.

        Raises:
            ValueError: for unknown keys or invalid values.
        """
        if not isinstance(state, dict):
            raise TypeError(f"state must be a dict, got {type(state).__name__}")
        unknown = set(state) - set(STATE_KEYS)
        if unknown:
            raise ValueError(
                f"unknown state keys {sorted(unknown)}; expected a subset of {STATE_KEYS}"
            )
        if "positions" in state:
            positions = check_positions(state["positions"], "state['positions']")
            if positions.shape != (2,):
                raise ValueError(f"state['positions'] must have shape (2,), got {positions.shape}")
        if "episode_steps" in state:
            steps = state["episode_steps"]
            if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 0:
                raise ValueError(f"state['episode_steps'] must be an integer >= 0, got {steps!r}")
        if "needs_reset" in state and not isinstance(state["needs_reset"], (bool, np.bool_)):
            raise ValueError(f"state['needs_reset'] must be a bool, got {state['needs_reset']!r}")
        if "rng_state" in state:
            try:
                self.np_random.bit_generator.state = state["rng_state"]
            except (TypeError, ValueError, KeyError) as err:
                raise ValueError(
                    f"state['rng_state'] is not a valid generator state: {err}"
                ) from None
        if "positions" in state:
            self._place(*positions.tolist())
            self._needs_reset = False
            self._last_active = None
        if "episode_steps" in state:
            self._episode_steps = int(state["episode_steps"])
        if "needs_reset" in state:
            self._needs_reset = bool(state["needs_reset"])

    # ---------------------------------------------------------------- helpers

    def _sample_start(self) -> tuple[float, float]:
        """A uniform position in the room outside the goal, by rejection sampling."""
        rng = self.np_random
        while True:
            x, y = (rng.random(2) * ROOM_SIZE).tolist()
            if not in_goal(x, y):
                return x, y

    def _place(self, x: float, y: float) -> None:
        self._x, self._y = x, y
        self._phi = potential(x, y, self.config)

    def _require_position(self) -> None:
        if self._x != self._x:  # NaN: never reset nor placed
            raise RuntimeError("the room has no agent yet: call reset() or set_state() first")
