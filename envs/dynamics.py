"""The rules of one LIDAR room, in numpy and plain Python: the reference dynamics.

This module is the one definition of *how* the room works; the constants it
uses come from :mod:`envs.room_config`. The single environment
(:class:`envs.lidar_room.LidarRoomEnv`) calls these functions directly; the
batched torch environment (:class:`envs.batched_room.BatchedLidarRoom`) builds
its tensors from the tables below and re-expresses the same rules in batched
tensor operations, and the tests check the two against each other.

Geometry tables (float64 numpy arrays, read-only):

* ``ACTUATOR_DIRECTIONS`` ``[50, 2]``: unit vector ``(cos, sin)`` of actuator
  ``j`` at angle ``2*pi*j/50``;
* ``RAY_DIRECTIONS`` ``[20, 2]``: unit vector of LIDAR ray ``k`` at angle
  ``2*pi*k/20``;
* ``LIDAR_WALLS``, ``LIDAR_INVERSE`` ``[2, 20]``: per axis (x, y) and ray, the
  coordinate of the wall the ray meets on that axis and ``1 / direction``, so
  that ``distance_k = min_axis (LIDAR_WALLS[a, k] - p[a]) * LIDAR_INVERSE[a, k]``
  (see :func:`lidar`).

Direction components smaller than ``1e-12`` in magnitude (``cos(pi/2)`` is
``6e-17`` in floating point) are set to exactly zero, so that a ray along an
axis never "sees" the wall it runs parallel to.

The rules (one room, position ``(x, y)``):

1. :func:`effective_actuators`: which actuators act. All active ones in the
   original task; in the modified task those whose ring neighbours ``j-1`` and
   ``j+1`` (mod 50) are both off.
2. velocity ``v = sum_j scale_j * speed * u_j`` over acting actuators ``j``
   (:func:`commanded_velocity` is the noise-free ``scale_j = 1`` case).
3. :func:`clip_to_room`: ``p' = clip(p + DT * v, 0, 10)`` coordinate-wise; the
   agent slides along a wall instead of leaving the room.
4. :func:`in_goal`: ``p'`` is terminal iff ``|p' - (5, 5)| <= 1``.
5. :func:`shaping_reward`: ``r = 1[terminal] + gamma * Phi(p') - Phi(p)`` with
   ``Phi(p) = -c * |p - q|^2`` (:func:`potential`) and, by default,
   ``Phi(p') := 0`` for terminal ``p'``.
6. :func:`lidar`: the observation, 20 distances to the walls from ``p'``.
"""

from __future__ import annotations

import numpy as np

from envs.room_config import (
    DT,
    GOAL,
    GOAL_RADIUS,
    N_ACTUATORS,
    N_RAYS,
    ROOM_SIZE,
    RoomConfig,
)

_SNAP = 1e-12  # direction components below this are exactly zero


def unit_vectors(n: int) -> np.ndarray:
    """Unit vectors at the ``n`` equally spaced angles ``2*pi*i/n``, ``i = 0..n-1``.

    Returns:
        float64 array ``[n, 2]`` of ``(cos, sin)``, with components of magnitude
        below ``1e-12`` set to exactly ``0``.
    """
    angles = 2.0 * np.pi * np.arange(n) / n
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    directions[np.abs(directions) < _SNAP] = 0.0
    return directions


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


ACTUATOR_DIRECTIONS: np.ndarray = _readonly(unit_vectors(N_ACTUATORS))
RAY_DIRECTIONS: np.ndarray = _readonly(unit_vectors(N_RAYS))

#: Index of each actuator's ring neighbours ``j - 1`` and ``j + 1`` (mod 50).
RING_PREVIOUS: np.ndarray = _readonly((np.arange(N_ACTUATORS) - 1) % N_ACTUATORS)
RING_NEXT: np.ndarray = _readonly((np.arange(N_ACTUATORS) + 1) % N_ACTUATORS)


def _lidar_tables() -> tuple[np.ndarray, np.ndarray]:
    """``(walls, inverse)``, both ``[2, 20]``, for the ray-box distance of :func:`lidar`.

    A ray from ``p`` with direction component ``d`` on an axis meets that
    axis's wall ``10`` (if ``d > 0``) or ``0`` (if ``d < 0``) after
    ``(wall - p) / d``, which is ``>= 0`` for ``p`` in the room (exactly ``0``
    on the wall it points into). With ``d == 0`` it never meets either:
    ``wall = inf`` and ``inverse = 1`` give distance ``inf`` for that axis.
    """
    d = RAY_DIRECTIONS.T  # [2, 20]
    walls = np.where(d > 0, ROOM_SIZE, np.where(d < 0, 0.0, np.inf))
    inverse = 1.0 / np.where(d != 0, d, 1.0)
    return walls, inverse


LIDAR_WALLS, LIDAR_INVERSE = (_readonly(t) for t in _lidar_tables())
_WALL_X, _WALL_Y = LIDAR_WALLS
_INV_X, _INV_Y = LIDAR_INVERSE


def lidar(x: float, y: float) -> np.ndarray:
    """The 20 LIDAR readings from position ``(x, y)`` in the room.

    Reading ``k`` is the distance along the ray at angle ``2*pi*k/20`` to the
    first wall it meets: in ``[0, sqrt(200)]``; ``0`` for a ray pointing out
    of a wall the position lies on.

    Returns:
        float32 array ``[20]`` (a new array on every call).
    """
    return np.minimum((_WALL_X - x) * _INV_X, (_WALL_Y - y) * _INV_Y).astype(np.float32)


def effective_actuators(active: np.ndarray, modified: bool) -> np.ndarray:
    """Which actuators produce velocity, given which are switched on.

    Args:
        active: bool array ``[..., 50]``, ``True`` where an actuator is on.
        modified: the paper's modified task: an actuator acts only if both
            ring neighbours ``j-1`` and ``j+1`` (mod 50) are off.

    Returns:
        bool array ``[..., 50]`` (``active`` itself in the original task).
    """
    if not modified:
        return active
    return active & ~(active[..., RING_PREVIOUS] | active[..., RING_NEXT])


def actuator_vectors(config: RoomConfig) -> np.ndarray:
    """Velocity contributed by each acting actuator: ``speed * u_j``, float64 ``[50, 2]``."""
    return config.actuator_speed * ACTUATOR_DIRECTIONS


def commanded_velocity(active: np.ndarray, config: RoomConfig) -> np.ndarray:
    """The noise-free velocity of actuator patterns, after the modified-task rule.

    Args:
        active: bool array ``[..., 50]``.
        config: the room's parameters (task and actuator speed).

    Returns:
        float64 array ``[..., 2]``; its norm is the "movement speed" (at most
        about 3.98 in both tasks).
    """
    return effective_actuators(active, config.modified) @ actuator_vectors(config)


def clip_to_room(x: float, y: float) -> tuple[float, float]:
    """Clip a position coordinate-wise to the room ``[0, 10]^2`` (the agent slides along walls)."""
    return min(max(x, 0.0), ROOM_SIZE), min(max(y, 0.0), ROOM_SIZE)


def in_goal(x: float, y: float) -> bool:
    """Whether ``(x, y)`` is terminal: within distance ``1`` of ``(5, 5)``, boundary included."""
    dx = x - GOAL[0]
    dy = y - GOAL[1]
    return dx * dx + dy * dy <= GOAL_RADIUS * GOAL_RADIUS


def potential(x: float, y: float, config: RoomConfig) -> float:
    """The shaping potential ``Phi(p) = -c |p - q|^2`` (c = shaping_scale, q = shaping_point).

    Returns:
        ``Phi`` at ``(x, y)``, a float ``<= 0``.
    """
    qx, qy = config.shaping_point
    dx = x - qx
    dy = y - qy
    return -config.shaping_scale * (dx * dx + dy * dy)


def shaping_reward(phi: float, phi_next: float, terminated: bool, config: RoomConfig) -> float:
    """The potential-based shaping ``F = gamma * Phi(s') - Phi(s)``.

    Args:
        phi: ``Phi`` of the position before the step.
        phi_next: ``Phi`` of the position after the step.
        terminated: whether the position after the step is terminal; with
            ``terminal_potential == "zero"`` its potential is taken as ``0``.
        config: the room's parameters (``gamma``, ``terminal_potential``).
    """
    if terminated and config.terminal_potential == "zero":
        phi_next = 0.0
    return config.gamma * phi_next - phi


def step_displacement_matrix(config: RoomConfig) -> np.ndarray:
    """Displacement per step of each acting actuator, ``DT * speed * u_j``: float64 ``[50, 2]``."""
    return DT * actuator_vectors(config)


def check_positions(positions: object, name: str = "positions") -> np.ndarray:
    """Check that ``positions`` are points of the room and return them as float64.

    Args:
        positions: array-like ``[..., 2]`` of ``(x, y)`` with every coordinate
            finite and in ``[0, 10]``.
        name: what to call the argument in error messages.

    Returns:
        float64 array of the same shape (a copy).

    Raises:
        ValueError: wrong shape, non-finite values, or a point outside the room.
    """
    try:
        array = np.array(positions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be real (x, y) pairs, could not convert: {err}") from None
    if array.ndim < 1 or array.shape[-1] != 2:
        raise ValueError(f"{name} must have shape [..., 2] (x, y), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array}")
    if (array < 0.0).any() or (array > ROOM_SIZE).any():
        raise ValueError(f"{name} must lie in the room [0, {ROOM_SIZE:g}]^2, got {array}")
    return array
