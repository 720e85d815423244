"""Drawing a LIDAR room as an RGB image, by numpy rasterisation (no display, no pygame).

:func:`render_frame` draws, on a square canvas with the room's y axis pointing
up:

* the room (light floor, dark walls);
* the goal disc of radius 1 around ``(5, 5)`` (green);
* the shaping point ``q`` the misleading potential pulls towards (red ring);
* the agent's 20 LIDAR rays, from the agent to where each meets a wall
  (light blue);
* the 50 actuators as short spokes around the agent: grey when off, orange
  when on and acting, pale orange when on but suppressed by the modified
  task's neighbour rule;
* the agent (blue disc).

The static part (room, goal, shaping point) is drawn once per canvas size and
shaping point and copied for each frame.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from envs.dynamics import ACTUATOR_DIRECTIONS, RAY_DIRECTIONS, effective_actuators, lidar
from envs.room_config import GOAL, GOAL_RADIUS, N_ACTUATORS, ROOM_SIZE, RoomConfig

#: Default canvas side in pixels.
RENDER_SIZE = 400
_MARGIN = 10  # pixels between the canvas edge and the room's walls

_OUTSIDE = (255, 255, 255)
_FLOOR = (238, 238, 238)
_WALL = (40, 40, 40)
_GOAL = (140, 205, 140)
_SHAPING = (215, 40, 40)
_RAY = (140, 175, 230)
_SPOKE_OFF = (175, 175, 175)
_SPOKE_ON = (235, 110, 0)
_SPOKE_SUPPRESSED = (250, 205, 150)
_AGENT = (30, 60, 190)

_AGENT_RADIUS = 0.15  # room units
_SPOKE_INNER = 0.2
_SPOKE_OUTER = 0.7


class _Canvas:
    """An RGB image ``[size, size, 3]`` uint8 with room-to-pixel coordinates."""

    def __init__(self, image: np.ndarray) -> None:
        self.image = image
        self.size = image.shape[0]
        self.scale = (self.size - 2 * _MARGIN - 1) / ROOM_SIZE  # pixels per room unit

    def to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """Room ``(x, y)`` to ``(column, row)``; row 0 is the top of the room (y = 10)."""
        return _MARGIN + x * self.scale, self.size - 1 - _MARGIN - y * self.scale

    def disc(self, x: float, y: float, radius: float, color: tuple[int, int, int]) -> None:
        """Fill the disc of ``radius`` room units around ``(x, y)``."""
        self._disc_px(*self.to_pixel(x, y), radius * self.scale, color)

    def ring(self, x: float, y: float, r_in: float, r_out: float, color) -> None:
        """Fill the annulus between ``r_in`` and ``r_out`` pixels around room ``(x, y)``."""
        self._disc_px(*self.to_pixel(x, y), r_out, color, r_in)

    def _disc_px(self, col: float, row: float, r_out: float, color, r_in: float = 0.0) -> None:
        lo_r, hi_r = max(int(row - r_out), 0), min(int(row + r_out) + 2, self.size)
        lo_c, hi_c = max(int(col - r_out), 0), min(int(col + r_out) + 2, self.size)
        rows, cols = np.ogrid[lo_r:hi_r, lo_c:hi_c]
        d2 = (rows - row) ** 2 + (cols - col) ** 2
        mask = (d2 <= r_out * r_out) & (d2 >= r_in * r_in)
        self.image[lo_r:hi_r, lo_c:hi_c][mask] = color

    def line(self, p0, p1, color: tuple[int, int, int], width: int = 1) -> None:
        """Draw the segment between room points ``p0`` and ``p1``, ``width`` pixels wide."""
        c0, r0 = self.to_pixel(*p0)
        c1, r1 = self.to_pixel(*p1)
        n = int(max(abs(c1 - c0), abs(r1 - r0))) + 2
        t = np.linspace(0.0, 1.0, n)
        cols = np.rint(c0 + t * (c1 - c0)).astype(np.intp)
        rows = np.rint(r0 + t * (r1 - r0)).astype(np.intp)
        for dr in range(-(width // 2), width - width // 2):
            for dc in range(-(width // 2), width - width // 2):
                r = np.clip(rows + dr, 0, self.size - 1)
                c = np.clip(cols + dc, 0, self.size - 1)
                self.image[r, c] = color


@lru_cache(maxsize=8)
def _background(size: int, shaping_point: tuple[float, float]) -> np.ndarray:
    """The static part of a frame: room, walls, goal disc and shaping point."""
    canvas = _Canvas(np.empty((size, size, 3), dtype=np.uint8))
    canvas.image[:] = _OUTSIDE
    c0, r0 = canvas.to_pixel(0.0, ROOM_SIZE)
    c1, r1 = canvas.to_pixel(ROOM_SIZE, 0.0)
    canvas.image[round(r0) : round(r1) + 1, round(c0) : round(c1) + 1] = _FLOOR
    canvas.disc(*GOAL, GOAL_RADIUS, _GOAL)
    corners = [(0.0, 0.0), (ROOM_SIZE, 0.0), (ROOM_SIZE, ROOM_SIZE), (0.0, ROOM_SIZE)]
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        canvas.line(a, b, _WALL, width=3)
    canvas.ring(*shaping_point, 3.0, 6.0, _SHAPING)
    canvas.image.flags.writeable = False
    return canvas.image


def render_frame(
    position: tuple[float, float],
    config: RoomConfig,
    active: np.ndarray | None = None,
    size: int = RENDER_SIZE,
) -> np.ndarray:
    """Draw one room with its agent at ``position``.

    Args:
        position: the agent's ``(x, y)`` in the room.
        config: the room's parameters (task rule for the spokes, shaping point).
        active: bool ``[50]``, which actuators are on (``None``: all off), e.g.
            the last action taken.
        size: canvas side in pixels (at least 64).

    Returns:
        uint8 array ``[size, size, 3]`` (RGB), a new array on every call.
    """
    if size < 64:
        raise ValueError(f"size must be at least 64 pixels, got {size}")
    x, y = float(position[0]), float(position[1])
    canvas = _Canvas(_background(size, config.shaping_point).copy())
    for distance, (ux, uy) in zip(lidar(x, y).tolist(), RAY_DIRECTIONS, strict=True):
        canvas.line((x, y), (x + distance * ux, y + distance * uy), _RAY)
    if active is None:
        active = np.zeros(N_ACTUATORS, dtype=bool)
    active = np.asarray(active, dtype=bool)
    acting = effective_actuators(active, config.modified)
    spokes = [
        (~active, _SPOKE_OFF, 1),
        (active & ~acting, _SPOKE_SUPPRESSED, 2),
        (acting, _SPOKE_ON, 2),
    ]
    for selected, color, width in spokes:  # "on" last, so it is drawn on top
        for ux, uy in ACTUATOR_DIRECTIONS[selected]:
            inner = (x + _SPOKE_INNER * ux, y + _SPOKE_INNER * uy)
            outer = (x + _SPOKE_OUTER * ux, y + _SPOKE_OUTER * uy)
            canvas.line(inner, outer, color, width=width)
    canvas.disc(x, y, _AGENT_RADIUS, _AGENT)
    return canvas.image
