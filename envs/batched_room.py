"""N independent LIDAR rooms stepped together in torch: a Gymnasium ``VectorEnv``.

:class:`BatchedLidarRoom` runs the rules of :mod:`envs.dynamics` for ``N``
rooms at once in a fixed, short sequence of tensor operations (about 25 per
step, no Python loop over rooms), on CPU or CUDA (``device=``).

Two backends step the rooms (``backend=``): ``"torch"``, the tensor code
below, the reference, on any device; and ``"native"``, one call of the C
step of ``envs/room.c`` (:mod:`envs.native_room`), CPU only, which gives the
same floats (bit-identical: same positions, readings, rewards, ends and
speeds) with the same random stream (the draws stay with the torch
generator), 20-50 times faster for a few rooms. ``"auto"`` (the default)
takes the C step on the CPU when it could be built (``COAGENTS_NATIVE=0``
turns it off). A copy (``copy.deepcopy``, ``pickle``; the trainer's evaluation
env is one) is an independent batch of rooms in the same state that steps
exactly as the original would; a C-stepped one builds a C step of its own.

It is a *torch* environment: it takes and returns torch tensors on its
device, so that a trainer consumes them without copies.

* ``step(actions)``: ``actions`` is a tensor (or numpy array) ``[N, 50]`` of
  0/1 values, dtype bool, uint8, any int or any float. It returns
  ``(obs, reward, terminated, truncated, info)``: float32 ``[N, 20]``,
  float32 ``[N]``, bool ``[N]``, bool ``[N]``, dict; new tensors each step.
* ``reset(seed=None, options=None)`` returns ``(obs, {})``; ``options`` may
  hold ``"reset_mask"`` (bool ``[N]``) to restart only some rooms.

Autoreset (``autoreset_mode``, also in ``metadata["autoreset_mode"]``):

* ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): a room that ended
  returns its terminal observation; on the *next* call to ``step`` it is
  reset, its action ignored, and it returns its new first observation with
  reward 0 and ``terminated = truncated = False``.
* ``AutoresetMode.SAME_STEP``: a room that ends is reset within the same
  step; the returned ``obs`` row is the new episode's first observation,
  ``reward``/``terminated``/``truncated`` are those of the final transition,
  and ``info`` also holds ``"final_obs"`` (float32 ``[N, 20]``, the terminal
  observations in the rows that ended), ``"_final_obs"`` (bool ``[N]``,
  which rows ended) and ``"final_episode_steps"`` (int64 ``[N]``, the length
  of the episodes that ended, 0 elsewhere).

Every step's ``info`` holds two speeds of the transition just taken, float32
``[N]`` (0 for a room restarting in ``NEXT_STEP`` mode):

* ``"speed"``: the noise-free **commanded** speed ``|action_velocity(a)|``
  (the paper's "movement speed": what the actuators command, walls ignored);
* ``"moved_speed"``: the speed the agent **moved**, ``|p' - p| / dt``, with
  the velocity noise and the walls (a room pushed into a wall moves less).

The ``final_*`` keys appear only on steps where a room ended. One device
synchronisation per step remains: whether any room ended (it decides the
cheap path); resets synchronise a little more.

:meth:`BatchedLidarRoom.task_hook` gives the trainer's task hook
(:class:`envs.task.LidarRoomTask`: both speeds and the straight-line steps
per episode, the motor-primitive pictures).

Randomness comes from one ``torch.Generator`` on the device, seeded by
``reset(seed=...)``: the same seed and actions give the same trajectories on
the same device (CPU and CUDA streams differ).

Positions are float32; LIDAR readings, terminal test and rewards agree with
the float64 single room (:class:`envs.lidar_room.LidarRoomEnv`) to about
``1e-6`` for the same position, action and noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import logger, spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.actions import TORCH_ACTION_DTYPES, active_from_torch
from envs.dynamics import (
    ACTUATOR_DIRECTIONS,
    LIDAR_INVERSE,
    LIDAR_WALLS,
    RING_NEXT,
    RING_PREVIOUS,
    check_positions,
)
from envs.render import render_frame
from envs.room_config import (
    DT,
    GOAL,
    GOAL_RADIUS,
    MAX_LIDAR,
    N_ACTUATORS,
    N_RAYS,
    ROOM_SIZE,
    RoomConfig,
)

RENDER_MODES = ("rgb_array",)
AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
STATE_KEYS = ("positions", "rng_state", "episode_steps", "needs_reset")


def _parse_autoreset_mode(mode: object) -> AutoresetMode:
    """An :class:`AutoresetMode` from the enum, its value (``"SameStep"``) or its name."""
    if isinstance(mode, str):
        by_text = {m.value.lower(): m for m in AutoresetMode} | {
            m.name.lower(): m for m in AutoresetMode
        }
        mode = by_text.get(mode.lower(), mode)
    if mode not in AUTORESET_MODES:
        raise ValueError(
            "autoreset_mode must be AutoresetMode.NEXT_STEP or AutoresetMode.SAME_STEP, "
            f"got {mode!r}"
        )
    return mode  # type: ignore[return-value]


def _parse_device(device: object) -> torch.device:
    try:
        parsed = torch.device(device)  # type: ignore[arg-type]
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"device must name a torch device, got {device!r}: {err}") from None
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available")
    return parsed


#: the actuators' terms padded to a power of two for :func:`pairwise_sum`
_TREE = 64


def pairwise_sum(terms: torch.Tensor) -> torch.Tensor:
    """``terms`` ``[M, 50, 2]`` summed over the actuators in a fixed pairwise order: ``[M, 2]``.

    Zero-padded to 64 terms, then halves added elementwise (term ``j`` plus
    term ``j + 32``, and so on down to one): every addition is one float
    rounding that no library may reorder, so the sum is the same on every
    CPU, BLAS and GPU, and ``envs/room.c`` makes the same additions. (A
    matrix product sums in its library's order: MKL's kernels for AVX-512
    chain fused multiply-adds, its AVX2 ones multiply and add apart, so the
    noisy displacement, whose products are not exact, differed between
    machines.)
    """
    x = torch.nn.functional.pad(terms, (0, 0, 0, _TREE - terms.shape[1]))
    width = _TREE // 2
    while width:
        x = x[:, :width] + x[:, width : 2 * width]
        width //= 2
    return x[:, 0]


class BatchedLidarRoom(VectorEnv):
    """``num_envs`` independent LIDAR rooms of Thomas & Barto (2011), batched in torch.

    Args:
        num_envs: number of rooms ``N >= 1``.
        modified, noise, noise_mode, shaping_scale, gamma, shaping_point,
            terminal_potential: the room's parameters, as for
            :class:`envs.lidar_room.LidarRoomEnv` (see :class:`envs.RoomConfig`).
        device: torch device of every tensor taken and returned.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default) or
            ``AutoresetMode.SAME_STEP`` (or their string values).
        max_episode_steps: truncate episodes after this many steps (``None``:
            never; the trainer imposes its own caps).
        validate: check every step that action values are 0/1 (costs three
            tensor operations and a synchronisation for non-bool actions on
            the torch backend, next to nothing on the native one; shape and
            dtype are always checked).
        render_mode: ``None`` or ``"rgb_array"``.
        backend: ``"auto"`` (default: the C step on the CPU where it builds),
            ``"native"`` (the C step, or an error saying why not) or
            ``"torch"`` (see the module docs).

    Raises:
        ValueError: for an invalid argument, naming it.
    """

    metadata: dict[str, Any] = {
        "render_modes": list(RENDER_MODES),
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "torch_tensors": True,  # (step takes and returns torch tensors: coagents.vector_env)
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        modified: bool = False,
        noise: float = 0.1,
        noise_mode: str = "global",
        shaping_scale: float = 0.01,
        gamma: float = 0.99,
        shaping_point: tuple[float, float] = (3.0, 6.0),
        terminal_potential: str = "zero",
        device: str | torch.device = "cpu",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        validate: bool = True,
        render_mode: str | None = None,
        backend: str = "auto",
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
        if (
            not isinstance(num_envs, (int, np.integer))
            or isinstance(num_envs, bool)
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, (int, np.integer))
            or isinstance(max_episode_steps, bool)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}"
            )
        if not isinstance(validate, bool):
            raise ValueError(f"validate must be a bool, got {validate!r}")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}"
            )
        self.autoreset_mode = _parse_autoreset_mode(autoreset_mode)
        self.device = _parse_device(device)
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.validate = validate
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}

        self.single_observation_space = spaces.Box(0.0, MAX_LIDAR, (N_RAYS,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = spaces.MultiBinary(N_ACTUATORS)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        cfg = self.config
        f32 = {"dtype": torch.float32, "device": self.device}
        velocity = cfg.actuator_speed * ACTUATOR_DIRECTIONS  # [50, 2] float64
        self._velocity = torch.tensor(velocity, **f32)  # [50, 2]
        self._displacement = torch.tensor(DT * velocity, **f32)  # [50, 2]
        # Modified rule as one product: (a @ (I - ring adjacency))_j is a_j
        # minus the number of neighbours on: 1 exactly where a_j = 1 and both
        # neighbours are off, <= 0 elsewhere; clamping at 0 leaves the acting ones.
        suppress = np.eye(N_ACTUATORS)
        suppress[RING_PREVIOUS, np.arange(N_ACTUATORS)] -= 1.0
        suppress[RING_NEXT, np.arange(N_ACTUATORS)] -= 1.0
        self._suppress = torch.tensor(suppress, **f32)  # [50, 50]
        self._points = torch.tensor([GOAL, cfg.shaping_point], **f32)  # [2, 2]: goal, q
        self._goal = self._points[0]
        self._walls = torch.tensor(LIDAR_WALLS, **f32)  # [2, 20]
        self._inverse = torch.tensor(LIDAR_INVERSE, **f32)  # [2, 20]
        self._zero_terminal = cfg.terminal_potential == "zero"
        self._noise_low, self._noise_high = cfg.noise_bounds
        n_factors = N_ACTUATORS if cfg.noise_mode == "actuator" else 1
        self._scale = torch.ones(self.num_envs, n_factors, **f32) if cfg.noise > 0 else None

        self.generator = torch.Generator(device=self.device)
        self.generator.seed()  # unseeded reset(): a nondeterministic start, as Gymnasium's
        self._pos: torch.Tensor | None = None  # [N, 2] float32
        self._d2s: torch.Tensor | None = None  # [N], |pos - q|^2 of the current positions
        self._steps = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        # NEXT_STEP: rooms that ended on the last step (never a tensor handed out)
        self._no_pending = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._pending = self._no_pending
        self._pending_any = False
        # the C step's "episode ended" flags [N], overwritten every step: copied where
        # they outlive it (info["_final_obs"], the rooms NEXT_STEP restarts)
        self._done = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        # templates of the C step's float outputs (obs [N, 20], reward and speeds [N])
        self._obs_like = torch.zeros(self.num_envs, N_RAYS, **f32)
        self._real_like = torch.zeros(self.num_envs, **f32)
        self._last_actions: torch.Tensor | None = None
        self._native = self._native_step(backend)
        self.backend = "torch" if self._native is None else "native"

    def __getstate__(self) -> dict[str, Any]:
        """What a copy or a pickle takes: every attribute but the C step's handle.

        The handle holds the library (function pointers, which cannot be
        copied) and a ``room_t`` whose address the C calls use: a copied
        struct would still be stepped through the original's address.
        :meth:`__setstate__` builds the copy its own from the copied constants.
        """
        state = self.__dict__.copy()
        state["_native"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore a copy; a room stepped in C gets a new ``room_t`` of its own (or the
        torch step, the same floats, where the C step cannot be built here)."""
        self.__dict__.update(state)
        if self.backend == "native":
            self._native = self._native_step("auto")
            self.backend = "torch" if self._native is None else "native"

    def _native_step(self, backend: str):
        """The C step for ``backend``, or ``None`` for the torch step."""
        from envs import native_room

        if backend not in native_room.BACKENDS:
            raise ValueError(f"backend must be one of {native_room.BACKENDS}, got {backend!r}")
        if backend == "torch":
            return None
        problem = None
        if self.device.type != "cpu":
            problem = f"it runs on {self.device} (the C step is CPU code)"
        elif native_room.library() is None:
            problem = f"the C room step is unavailable ({native_room.failure() or 'turned off'})"
        if problem is None:
            return native_room.NativeStep(self)
        if backend == "native":
            raise ValueError(f"backend='native' but {problem}; use backend='auto'")
        return None

    # ------------------------------------------------------------------ gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Start new episodes at uniformly random positions outside the goal.

        Args:
            seed: seeds the torch generator (and Gymnasium's ``np_random``).
            options: ``None``, or a dict with only ``"reset_mask"``: bool
                ``[N]`` (tensor or array); then only those rooms restart and
                the others keep their state.

        Returns:
            ``(obs, {})``, ``obs`` float32 ``[N, 20]`` on the device.
        """
        super().reset(seed=seed)
        if seed is not None:
            self.generator.manual_seed(int(seed))
        mask = None
        if options:
            unknown = set(options) - {"reset_mask"}
            if unknown:
                raise ValueError(
                    f"unknown reset options {sorted(unknown)}; only 'reset_mask' exists"
                )
            mask = self._as_mask(options["reset_mask"], "options['reset_mask']")
        if mask is None:
            self._pos = self._sample_starts(self.num_envs)
            self._d2s = self._squared_distance_to_q(self._pos)
            self._steps.zero_()
            self._pending = self._no_pending
        else:
            self._require_reset()
            self._reset_rooms(mask)
            self._pending = self._pending & ~mask
        self._pending_any = bool(self._pending.any())
        self._last_actions = None
        return self._lidar(self._pos), {}

    def step(
        self, actions: torch.Tensor | np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Apply one actuator pattern per room for one time step.

        Args:
            actions: 0/1 tensor or numpy array ``[N, 50]``.

        Returns:
            ``(obs, reward, terminated, truncated, info)``: float32 ``[N, 20]``,
            float32 ``[N]``, bool ``[N]``, bool ``[N]``, dict (see the module
            docstring for the autoreset modes and ``info``: always
            ``"speed"`` and ``"moved_speed"``, ``[N]``).

        Raises:
            RuntimeError: before :meth:`reset`.
            TypeError, ValueError: for invalid actions.
        """
        if self._pos is None:
            raise RuntimeError("BatchedLidarRoom.step called before reset()")
        if self._native is not None:
            return self._step_native(actions)
        acts = active_from_torch(actions, self.num_envs, self.device, self.validate)
        scale = self._draw_noise()
        frozen = None
        if self._pending_any:  # NEXT_STEP: restart the rooms that ended last step
            frozen = self._pending
            self._reset_rooms(frozen)
        start = self._pos.clone()
        obs, reward, terminated, d2s, commanded = self._dynamics(
            self._pos, self._d2s, acts, scale, frozen, speed=True
        )
        self._d2s = d2s
        # the speed moved: displacement per unit time, walls and noise included
        moved = torch.linalg.vector_norm(self._pos - start, dim=1).div_(DT)
        steps = self._steps.add_(1)
        if frozen is not None:
            reward.masked_fill_(frozen, 0.0)
            steps.masked_fill_(frozen, 0)
            commanded.masked_fill_(frozen, 0.0)
        if self.max_episode_steps is None:
            truncated = torch.zeros_like(terminated)
            done = terminated
        else:
            truncated = steps >= self.max_episode_steps
            done = terminated | truncated
        self._last_actions = acts
        any_done = bool(done.any())
        info: dict[str, Any] = {"speed": commanded, "moved_speed": moved}
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if any_done:
                info["final_obs"] = obs.clone()
                info["_final_obs"] = done.clone()
                info["final_episode_steps"] = steps.masked_fill(~done, 0)
                self._reset_rooms(done, obs)
        else:
            self._pending = done.clone() if any_done else self._no_pending
            self._pending_any = any_done
        return obs, reward, terminated, truncated, info

    def _step_native(self, actions):
        """:meth:`step` by the C step (the same draws, in the same order, and floats)."""
        acts = self._native_actions(actions)
        scale = self._draw_noise()
        frozen = None
        if self._pending_any:  # NEXT_STEP: restart the rooms that ended last step
            frozen = self._pending
            self._native.restart(self, frozen, int(frozen.sum()), None)
        n, like, done, real = self.num_envs, torch.empty_like, self._done, self._real_like
        # new tensors every step (callers may keep them), one allocation each: fewer
        # calls into torch than views of shared ones; each like a template of the env's
        # own, so that a default dtype or device the caller set never reaches the C step
        obs, reward, speed, moved = like(self._obs_like), like(real), like(real), like(real)
        terminated, truncated = like(done), like(done)
        ended = self._native.step(
            acts,
            self.validate,
            scale,
            frozen,
            self._pos,
            self._d2s,
            self._steps,
            obs,
            (reward, speed, moved),
            (terminated, truncated, done),
        )
        if ended < 0:  # a value other than 0/1: the torch check says which
            active_from_torch(acts, n, self.device, validate=True)
            raise ValueError(f"actions row {-1 - ended} must hold only 0 and 1")  # (not reached)
        self._last_actions = acts
        info: dict[str, Any] = {"speed": speed, "moved_speed": moved}
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if ended:
                info["final_obs"] = obs.clone()
                info["_final_obs"] = done.clone()
                info["final_episode_steps"] = self._steps.masked_fill(~done, 0)
                self._native.restart(self, done, ended, obs)
        else:
            self._pending = done.clone() if ended else self._no_pending
            self._pending_any = ended > 0
        return obs, reward, terminated, truncated, info

    def _native_actions(self, actions) -> torch.Tensor:
        """``actions`` as a contiguous CPU tensor the C step reads (checked as
        :func:`envs.actions.active_from_torch` checks them; values in C)."""
        # the network's own output, every check in one go: coagents.native.handoff.ready's
        # (not imported here: the rooms run without the library) and the shape
        if (
            type(actions) is torch.Tensor
            and actions.dtype is torch.long  # (an integer tensor never requires grad)
            and actions.shape == (self.num_envs, N_ACTUATORS)
            and actions.is_cpu
            and actions.is_contiguous()
            and not actions.is_neg()
            and actions.data_ptr()  # (0: no storage, e.g. a ZeroTensor)
        ):
            return actions
        if isinstance(actions, np.ndarray) and actions.dtype.kind in "biuf":
            actions = torch.from_numpy(actions)
        if (
            not isinstance(actions, torch.Tensor)
            or actions.dtype not in TORCH_ACTION_DTYPES
            or actions.shape != (self.num_envs, N_ACTUATORS)
        ):
            return active_from_torch(actions, self.num_envs, self.device, self.validate)  # raises
        from coagents.native.handoff import as_c_tensor
        from envs.native_room import ACTION_CODES

        # (float16, int32, ...: exactly as float32; a copy where C could not read them as given)
        dtype = actions.dtype if actions.dtype in ACTION_CODES else torch.float32
        return as_c_tensor(actions.detach(), dtype, "actions")

    def task_hook(self):
        """The trainer's task hook for these rooms (see :mod:`coagents.task`)."""
        from envs.task import LidarRoomTask

        return LidarRoomTask()

    def render(self, index: int = 0) -> np.ndarray | None:
        """The frame of room ``index`` (default 0): uint8 ``[400, 400, 3]``.

        Draws as :meth:`envs.lidar_room.LidarRoomEnv.render` does, with that
        room's last actions. Only one room is drawn (not a tuple of frames).
        Without a render mode it warns and returns ``None``.
        """
        if self.render_mode is None:
            logger.warn(
                "BatchedLidarRoom.render() called without a render mode; "
                'create the environment with render_mode="rgb_array"'
            )
            return None
        if self._pos is None:
            raise RuntimeError("BatchedLidarRoom.render called before reset()")
        if not -self.num_envs <= index < self.num_envs:
            raise ValueError(f"index must be in [-{self.num_envs}, {self.num_envs}), got {index}")
        active = None
        if self._last_actions is not None:
            active = (self._last_actions[index] > 0.5).cpu().numpy()
        return render_frame(self._pos[index].tolist(), self.config, active)

    # --------------------------------------------------------------- dynamics

    def transition(
        self,
        positions: torch.Tensor | np.ndarray,
        actions: torch.Tensor | np.ndarray,
        scales: float | torch.Tensor | np.ndarray = 1.0,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The deterministic step of ``M`` rooms given their noise: pure, state untouched.

        :meth:`step` is exactly this with ``scales`` drawn from the noise
        distribution (plus autoreset).

        Args:
            positions: ``[M, 2]`` points of the room.
            actions: 0/1 ``[M, 50]``.
            scales: velocity scale factors: a number, ``[M]`` or ``[M, 1]``
                (one factor per room on the whole velocity, as
                ``noise_mode="global"``) or ``[M, 50]`` (per actuator, as
                ``noise_mode="actuator"``); ``1.0`` is noise-free.

        Returns:
            ``(next_positions, obs, reward, terminated)``: float32 ``[M, 2]``,
            float32 ``[M, 20]``, float32 ``[M]``, bool ``[M]``.
        """
        pos = self._as_positions(positions, rows=None)
        m = pos.shape[0]
        acts = active_from_torch(actions, m, self.device, validate=True)
        scales = torch.as_tensor(scales, dtype=torch.float32, device=self.device)
        if scales.ndim == 0:
            scales = scales.expand(m, 1)
        elif scales.shape == (m,):
            scales = scales.unsqueeze(1)
        if scales.shape not in ((m, 1), (m, N_ACTUATORS)) or not bool(torch.isfinite(scales).all()):
            raise ValueError(
                f"scales must be a number or finite values of shape ({m},), ({m}, 1) or "
                f"({m}, {N_ACTUATORS}), got shape {tuple(scales.shape)}"
            )
        obs, reward, terminated, _, _ = self._dynamics(
            pos, self._squared_distance_to_q(pos), acts, scales, None
        )
        return pos, obs, reward, terminated

    def _dynamics(
        self,
        pos: torch.Tensor,
        d2s_old: torch.Tensor,
        acts: torch.Tensor,
        scale: torch.Tensor | None,
        frozen: torch.Tensor | None,
        speed: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The rules for ``M`` rooms; moves ``pos`` ``[M, 2]`` in place.

        Args:
            pos: positions, updated in place.
            d2s_old: ``|pos - q|^2`` before the step, ``[M]``.
            acts: float32 0/1 ``[M, 50]`` (not modified).
            scale: ``[M, 1]`` (whole velocity) or ``[M, 50]`` (per actuator)
                factors, or ``None`` for no noise.
            frozen: bool ``[M]`` rooms that must not move, or ``None``.
            speed: also compute the noise-free commanded speed ``[M]``
                (``|action_velocity(acts)|``).

        Returns:
            ``(obs [M, 20], reward [M], terminated [M], d2s_new [M], speed [M] or None)``.
        """
        acting = (acts @ self._suppress).clamp_(min=0.0) if self.config.modified else acts
        commanded = None
        if speed:  # the same product as action_velocity, so the same numbers
            commanded = (acting @ self._velocity).norm(dim=-1)
        if scale is not None and scale.shape[1] != 1:
            disp = pairwise_sum((acting * scale).unsqueeze(2) * self._displacement)
        else:
            disp = acting @ self._displacement  # [M, 2]
        if scale is not None and scale.shape[1] == 1:
            disp.mul_(scale)
        if frozen is not None:
            disp.masked_fill_(frozen.unsqueeze(1), 0.0)
        pos.add_(disp).clamp_(0.0, ROOM_SIZE)
        diff = pos.unsqueeze(1) - self._points  # [M, 2 points, 2 coords]
        d2 = diff.mul_(diff).sum(2)  # [M, 2]: |p - goal|^2, |p - q|^2
        terminated = d2[:, 0] <= GOAL_RADIUS * GOAL_RADIUS
        d2s = d2[:, 1]
        # F = gamma * Phi(p') - Phi(p) = c * (|p - q|^2 - gamma * |p' - q|^2)
        d2s_next = d2s.masked_fill(terminated, 0.0) if self._zero_terminal else d2s
        reward = torch.sub(d2s_old, d2s_next, alpha=self.config.gamma)
        reward.mul_(self.config.shaping_scale).add_(terminated)
        return self._lidar(pos), reward, terminated, d2s, commanded

    def _lidar(self, pos: torch.Tensor) -> torch.Tensor:
        """LIDAR readings ``[M, 20]`` from positions ``[M, 2]``, as :func:`envs.dynamics.lidar`."""
        return torch.sub(self._walls, pos.unsqueeze(2)).mul_(self._inverse).amin(1)

    def _squared_distance_to_q(self, pos: torch.Tensor) -> torch.Tensor:
        return (pos - self._points[1]).square_().sum(1)

    def _draw_noise(self) -> torch.Tensor | None:
        if self._scale is None:
            return None
        return self._scale.uniform_(self._noise_low, self._noise_high, generator=self.generator)

    def action_velocity(self, actions: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Noise-free commanded velocity of actuator patterns, after the modified-task rule.

        Args:
            actions: 0/1 tensor or array ``[..., 50]`` (any leading shape,
                e.g. ``[N, 50]`` or the 10 motor primitives ``[10, 50]``).

        Returns:
            float32 ``[..., 2]`` on the device; its norm is the "movement speed".
        """
        acts = active_from_torch(actions, None, self.device, validate=True)
        if self.config.modified:
            acts = (acts @ self._suppress).clamp_(min=0.0)
        return acts @ self._velocity

    # ------------------------------------------------------------------ state

    @property
    def positions(self) -> torch.Tensor:
        """The agents' positions: float32 ``[N, 2]`` on the device (a copy)."""
        self._require_reset()
        return self._pos.clone()

    @property
    def episode_steps(self) -> torch.Tensor:
        """Steps taken in each room's current episode: int64 ``[N]`` (a copy)."""
        return self._steps.clone()

    def get_state(self) -> dict[str, torch.Tensor]:
        """Everything needed to resume exactly: a dict of tensors

        * ``"positions"``: float32 ``[N, 2]`` on the device;
        * ``"rng_state"``: uint8 CPU tensor, the torch generator's state;
        * ``"episode_steps"``: int64 ``[N]``;
        * ``"needs_reset"``: bool ``[N]``, rooms that ended on the last step
          and restart on the next (``NEXT_STEP`` mode; all ``False`` otherwise).
        """
        self._require_reset()
        return {
            "positions": self._pos.clone(),
            "rng_state": self.generator.get_state(),
            "episode_steps": self._steps.clone(),
            "needs_reset": self._pending.clone(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore (part of) a state from :meth:`get_state` (tensors or arrays).

        Any subset of the keys may be given; the rest is kept. Setting
        ``"positions"`` without ``"needs_reset"`` clears pending restarts
        (the rooms continue from the given positions).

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
        new: dict[str, torch.Tensor] = {}
        if "positions" in state:
            new["positions"] = self._as_positions(state["positions"], rows=self.num_envs)
        elif self._pos is None:
            raise RuntimeError("set_state without 'positions' needs a reset() first")
        if "episode_steps" in state:
            steps = torch.as_tensor(state["episode_steps"]).to("cpu")
            if (
                steps.shape != (self.num_envs,)
                or steps.is_floating_point()
                or steps.dtype is torch.bool
            ):
                raise ValueError(
                    f"state['episode_steps'] must be integers of shape ({self.num_envs},), "
                    f"got {steps.dtype} {tuple(steps.shape)}"
                )
            if bool((steps < 0).any()):
                raise ValueError("state['episode_steps'] must be >= 0")
            new["episode_steps"] = steps.to(device=self.device, dtype=torch.int64)
        if "needs_reset" in state:
            new["needs_reset"] = self._as_mask(state["needs_reset"], "state['needs_reset']")
        if "rng_state" in state:
            rng_state = state["rng_state"]
            if not isinstance(rng_state, torch.Tensor) or rng_state.dtype is not torch.uint8:
                raise ValueError("state['rng_state'] must be a uint8 tensor from get_state()")
            try:
                self.generator.set_state(rng_state.cpu())
            except RuntimeError as err:
                raise ValueError(
                    f"state['rng_state'] is not a valid generator state: {err}"
                ) from None
        if "positions" in new:
            self._pos = new["positions"].contiguous()
            self._d2s = self._squared_distance_to_q(self._pos)
            self._pending = self._no_pending
            self._last_actions = None
        if "episode_steps" in new:
            self._steps = new["episode_steps"].contiguous().clone()
        if "needs_reset" in new:
            if self.autoreset_mode is not AutoresetMode.NEXT_STEP and bool(
                new["needs_reset"].any()
            ):
                raise ValueError("state['needs_reset'] can only be set in NEXT_STEP autoreset mode")
            self._pending = new["needs_reset"].clone()
        self._pending_any = bool(self._pending.any())

    # ---------------------------------------------------------------- helpers

    def _sample_starts(self, n: int) -> torch.Tensor:
        """``n`` uniform positions in the room outside the goal (rejection sampling): ``[n, 2]``."""
        chunks = []
        found = 0
        while found < n:
            need = n - found
            # about 3.1% of the room is goal: draw ~6% extra (and 8) to need one round
            cand = torch.rand(
                (need + need // 16 + 8, 2),
                generator=self.generator,
                dtype=torch.float32,
                device=self.device,
            ).mul_(ROOM_SIZE)
            outside = (cand - self._goal).square_().sum(1) > GOAL_RADIUS * GOAL_RADIUS
            cand = cand[outside][:need]
            chunks.append(cand)
            found += cand.shape[0]
        if len(chunks) == 1:
            return chunks[0]
        return torch.cat(chunks) if chunks else torch.empty(0, 2, device=self.device)

    def _reset_rooms(self, mask: torch.Tensor, obs: torch.Tensor | None = None) -> None:
        """Restart the rooms in bool ``mask`` ``[N]``; also write their first obs into ``obs``."""
        index = mask.nonzero().squeeze(1)
        if index.numel() == 0:
            return
        starts = self._sample_starts(index.numel())
        self._pos[index] = starts
        self._d2s[index] = self._squared_distance_to_q(starts)
        self._steps[index] = 0
        if obs is not None:
            obs[index] = self._lidar(starts)

    def _as_positions(self, positions: object, rows: int | None) -> torch.Tensor:
        """Checked float32 ``[rows, 2]`` positions on the device (a new tensor)."""
        if isinstance(positions, torch.Tensor):
            positions = positions.detach().cpu().numpy()
        array = check_positions(positions)
        if array.ndim != 2 or (rows is not None and array.shape[0] != rows):
            expected = f"({rows}, 2)" if rows is not None else "(M, 2)"
            raise ValueError(f"positions must have shape {expected}, got {array.shape}")
        return torch.tensor(array, dtype=torch.float32, device=self.device)

    def _as_mask(self, mask: object, name: str) -> torch.Tensor:
        """A bool ``[N]`` mask on the device."""
        if isinstance(mask, np.ndarray):
            mask = torch.from_numpy(mask)
        if not isinstance(mask, torch.Tensor) or mask.dtype is not torch.bool:
            raise ValueError(f"{name} must be a bool tensor or array of shape ({self.num_envs},)")
        if mask.shape != (self.num_envs,):
            raise ValueError(f"{name} must have shape ({self.num_envs},), got {tuple(mask.shape)}")
        # a tensor of the env's own (the C step reads it; the caller's stays theirs), whose
        # memory holds the values whatever kind of tensor gave them
        return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device).copy_(mask)

    def _require_reset(self) -> None:
        if self._pos is None:
            raise RuntimeError("the rooms have no agents yet: call reset() or set_state() first")
