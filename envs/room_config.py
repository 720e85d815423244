"""The constants and parameters of the paper's LIDAR room (Thomas & Barto 2011, Section 8).

Everything both implementations (the numpy single room and the torch batch of
rooms) must agree on lives here, once: the fixed geometry of the domain as
module constants, and the few tunable choices as the frozen dataclass
:class:`RoomConfig`, which validates itself on construction.

Fixed by the paper (module constants):

* the room is the square ``[0, ROOM_SIZE]^2`` with ``ROOM_SIZE = 10``;
* ``N_RAYS = 20`` LIDAR rays at angles ``2*pi*k/20``; a reading lies in
  ``[0, MAX_LIDAR]`` with ``MAX_LIDAR = sqrt(200)``, the room's diagonal;
* ``N_ACTUATORS = 50`` on/off actuators at angles ``2*pi*j/50``, each moving
  the agent at ``ACTUATOR_SPEED = 1/4`` (``MODIFIED_ACTUATOR_SPEED = 1/2`` in
  the modified task, where an actuator acts only if both ring neighbours are
  off); effects add;
* the time step ``DT = 0.1``: a step displaces the agent by ``DT * velocity``;
* the goal: every position within ``GOAL_RADIUS = 1`` of ``GOAL = (5, 5)``
  (the boundary included) is terminal.

Our choices where the paper is silent are the defaults of :class:`RoomConfig`
and are argued in ``docs/envs.md``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

ROOM_SIZE: float = 10.0
N_RAYS: int = 20
MAX_LIDAR: float = math.sqrt(2.0) * ROOM_SIZE  # sqrt(200), the room's diagonal
N_ACTUATORS: int = 50
ACTUATOR_SPEED: float = 0.25
MODIFIED_ACTUATOR_SPEED: float = 0.5
DT: float = 0.1
GOAL: tuple[float, float] = (5.0, 5.0)
GOAL_RADIUS: float = 1.0

#: How the velocity noise is applied (see :class:`RoomConfig`).
NOISE_MODES: tuple[str, ...] = ("global", "actuator")
#: What the shaping potential of a terminal state is (see :class:`RoomConfig`).
TERMINAL_POTENTIALS: tuple[str, ...] = ("zero", "state")


def _is_real(value: object) -> bool:
    """Whether ``value`` is a real number (bools excluded: ``True`` is no noise level)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class RoomConfig:
    """The tunable parameters of a LIDAR room; validated on construction.

    Args:
        modified: ``False`` for the original task (every active actuator moves
            the agent at 1/4); ``True`` for the paper's modified task (an
            active actuator acts, at 1/2, only if both ring neighbours
            ``j-1`` and ``j+1`` (mod 50) are off).
        noise: relative velocity noise ``eps`` in ``[0, 1)``; scale factors
            are drawn uniformly from ``[1 - eps, 1 + eps]``. The paper's "up
            to 10%" is ``0.1``; ``0.0`` makes the room deterministic given
            its start.
        noise_mode: ``"global"`` (default): one factor per step multiplies the
            whole velocity vector, so the commanded direction is kept and the
            mean speed is the commanded one; ``"actuator"``: an independent
            factor per actuator, which also perturbs the direction.
        shaping_scale: ``c >= 0`` in the potential ``Phi(p) = -c * |p - q|^2``
            (``0`` turns shaping off).
        gamma: discount ``gamma`` in ``(0, 1]`` of the shaping reward
            ``F = gamma * Phi(s') - Phi(s)``. The shaping leaves the optimal
            policies unchanged (is potential-based) only for a learner that
            discounts with this same ``gamma``. The paper's task as this
            project runs it (``conf/env/lidar_room*.yaml``) uses ``1.0`` while
            its learners discount with 0.97: a stated choice, with the run that
            shows what changes at 0.97, in docs/paper_network.md ("The shaping
            discount"). The Python default here, 0.99, is only the class's.
        shaping_point: ``q``, the point the (misleading) potential pulls
            towards; the paper's ``(3, 6)``. Must lie in the room.
        terminal_potential: ``"zero"`` (default): ``Phi(s') := 0`` when ``s'``
            is terminal, which keeps the optimal policies of the episodic task
            unchanged (the discounted shaping sum telescopes to ``-Phi(s0)``);
            ``"state"``: ``Phi`` of the actual terminal position.

    Raises:
        ValueError: naming the offending argument.
    """

    modified: bool = False
    noise: float = 0.1
    noise_mode: str = "global"
    shaping_scale: float = 0.01
    gamma: float = 0.99
    shaping_point: tuple[float, float] = (3.0, 6.0)
    terminal_potential: str = "zero"

    def __post_init__(self) -> None:
        if not isinstance(self.modified, bool):
            raise ValueError(f"modified must be a bool, got {self.modified!r}")
        if not _is_real(self.noise) or not 0.0 <= self.noise < 1.0:
            raise ValueError(f"noise must be a real number in [0, 1), got {self.noise!r}")
        if self.noise_mode not in NOISE_MODES:
            raise ValueError(f"noise_mode must be one of {NOISE_MODES}, got {self.noise_mode!r}")
        if not _is_real(self.shaping_scale) or not (
            math.isfinite(self.shaping_scale) and self.shaping_scale >= 0.0
        ):
            raise ValueError(
                f"shaping_scale must be a finite real number >= 0, got {self.shaping_scale!r}"
            )
        if not _is_real(self.gamma) or not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be a real number in (0, 1], got {self.gamma!r}")
        point = self.shaping_point
        try:
            qx, qy = (float(v) for v in point)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise ValueError(
                f"shaping_point must be a pair of real numbers, got {point!r}"
            ) from None
        if not (0.0 <= qx <= ROOM_SIZE and 0.0 <= qy <= ROOM_SIZE):
            raise ValueError(
                f"shaping_point must lie in the room [0, {ROOM_SIZE:g}]^2, got {point!r}"
            )
        # Normalise to plain floats (frozen dataclass: bypass __setattr__).
        object.__setattr__(self, "shaping_point", (qx, qy))
        for name in ("noise", "shaping_scale", "gamma"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.terminal_potential not in TERMINAL_POTENTIALS:
            raise ValueError(
                f"terminal_potential must be one of {TERMINAL_POTENTIALS}, "
                f"got {self.terminal_potential!r}"
            )

    @property
    def actuator_speed(self) -> float:
        """Speed of one acting actuator: 1/4 (original) or 1/2 (modified)."""
        return MODIFIED_ACTUATOR_SPEED if self.modified else ACTUATOR_SPEED

    @property
    def noise_bounds(self) -> tuple[float, float]:
        """The interval ``(1 - noise, 1 + noise)`` velocity scale factors are drawn from."""
        return (1.0 - self.noise, 1.0 + self.noise)
