"""The LIDAR room of Thomas & Barto (2011), Section 8, as Gymnasium environments.

Importing this package registers two ids, each with a single-room
``entry_point`` (:class:`LidarRoomEnv`, numpy) and a ``vector_entry_point``
(:class:`BatchedLidarRoom`, torch), and no time limit
(``max_episode_steps=None``: the trainer imposes its own caps):

* ``"LidarRoom-v0"``: the original task;
* ``"LidarRoomModified-v0"``: the modified task (an actuator acts only if
  both ring neighbours are off, at speed 1/2).

    >>> import gymnasium as gym
    >>> import envs  # noqa: F401  (registers the ids)
    >>> env = gym.make("LidarRoom-v0")                 # or gym.make("envs:LidarRoom-v0")
    >>> vec = gym.make_vec("LidarRoom-v0", num_envs=32,
    ...                    vectorization_mode="vector_entry_point", device="cpu")

See ``docs/envs.md`` for the rules, every choice made where the paper is
silent, and the extra methods (``transition``, ``action_velocity``,
``get_state``/``set_state``, ``positions``).
"""

from gymnasium.envs.registration import register, registry

from envs.batched_room import BatchedLidarRoom
from envs.lidar_room import LidarRoomEnv
from envs.room_config import (
    ACTUATOR_SPEED,
    DT,
    GOAL,
    GOAL_RADIUS,
    MAX_LIDAR,
    MODIFIED_ACTUATOR_SPEED,
    N_ACTUATORS,
    N_RAYS,
    ROOM_SIZE,
    RoomConfig,
)

ENV_IDS = {"LidarRoom-v0": False, "LidarRoomModified-v0": True}  # id -> modified

for _env_id, _modified in ENV_IDS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="envs.lidar_room:LidarRoomEnv",
            vector_entry_point="envs.batched_room:BatchedLidarRoom",
            max_episode_steps=None,
            kwargs={"modified": _modified},
        )

__all__ = [
    "ACTUATOR_SPEED",
    "BatchedLidarRoom",
    "DT",
    "ENV_IDS",
    "GOAL",
    "GOAL_RADIUS",
    "LidarRoomEnv",
    "MAX_LIDAR",
    "MODIFIED_ACTUATOR_SPEED",
    "N_ACTUATORS",
    "N_RAYS",
    "ROOM_SIZE",
    "RoomConfig",
]
