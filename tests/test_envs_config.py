"""RoomConfig and constructor validation: invalid arguments raise ValueError naming them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from envs import (
    ACTUATOR_SPEED,
    DT,
    GOAL,
    GOAL_RADIUS,
    MAX_LIDAR,
    MODIFIED_ACTUATOR_SPEED,
    N_ACTUATORS,
    N_RAYS,
    ROOM_SIZE,
    BatchedLidarRoom,
    LidarRoomEnv,
    RoomConfig,
)


def test_paper_constants():
    assert ROOM_SIZE == 10.0
    assert N_RAYS == 20
    assert N_ACTUATORS == 50
    assert ACTUATOR_SPEED == 0.25
    assert MODIFIED_ACTUATOR_SPEED == 0.5
    assert DT == 0.1
    assert GOAL == (5.0, 5.0)
    assert GOAL_RADIUS == 1.0
    assert pytest.approx(math.sqrt(200.0), abs=1e-12) == MAX_LIDAR


def test_defaults_are_the_documented_choices():
    cfg = RoomConfig()
    assert cfg.modified is False
    assert cfg.noise == 0.1
    assert cfg.noise_mode == "global"
    assert cfg.shaping_scale == 0.01
    assert cfg.gamma == 0.99
    assert cfg.shaping_point == (3.0, 6.0)
    assert cfg.terminal_potential == "zero"
    assert cfg.noise_bounds == pytest.approx((0.9, 1.1))
    assert cfg.actuator_speed == 0.25
    assert RoomConfig(modified=True).actuator_speed == 0.5


def test_valid_edge_values_are_accepted():
    RoomConfig(noise=0.0)
    RoomConfig(noise=0.999)
    RoomConfig(gamma=1.0)
    RoomConfig(shaping_scale=0.0)
    RoomConfig(shaping_point=(0.0, 10.0))
    assert RoomConfig(shaping_point=np.array([1, 2])).shaping_point == (1.0, 2.0)
    assert RoomConfig(noise=np.float32(0.5)).noise == 0.5


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"noise": -0.01}, "noise"),
        ({"noise": 1.0}, "noise"),
        ({"noise": 1.5}, "noise"),
        ({"noise": float("nan")}, "noise"),
        ({"noise": "0.1"}, "noise"),
        ({"noise": True}, "noise"),
        ({"noise_mode": "per_step"}, "noise_mode"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": -0.5}, "gamma"),
        ({"gamma": 1.01}, "gamma"),
        ({"gamma": float("nan")}, "gamma"),
        ({"shaping_scale": -1e-3}, "shaping_scale"),
        ({"shaping_scale": float("inf")}, "shaping_scale"),
        ({"shaping_point": (3.0,)}, "shaping_point"),
        ({"shaping_point": (3.0, 6.0, 1.0)}, "shaping_point"),
        ({"shaping_point": (11.0, 6.0)}, "shaping_point"),
        ({"shaping_point": (3.0, -0.1)}, "shaping_point"),
        ({"shaping_point": "ab"}, "shaping_point"),
        ({"terminal_potential": "none"}, "terminal_potential"),
        ({"modified": 1}, "modified"),
    ],
)
def test_invalid_parameters_raise_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        RoomConfig(**kwargs)
    with pytest.raises(ValueError, match=name):
        LidarRoomEnv(**kwargs)
    with pytest.raises(ValueError, match=name):
        BatchedLidarRoom(2, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": -3}, "num_envs"),
        ({"num_envs": 2.0}, "num_envs"),
        ({"num_envs": True}, "num_envs"),
        ({"num_envs": "4"}, "num_envs"),
        ({"device": "not-a-device"}, "device"),
        ({"autoreset_mode": AutoresetMode.DISABLED}, "autoreset_mode"),
        ({"autoreset_mode": "sometimes"}, "autoreset_mode"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"max_episode_steps": 2.5}, "max_episode_steps"),
        ({"validate": "yes"}, "validate"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_invalid_batched_arguments_raise_naming_the_argument(kwargs, name):
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=name):
        BatchedLidarRoom(**kwargs)


def test_invalid_single_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        LidarRoomEnv(render_mode="human")


@pytest.mark.parametrize(
    ("given", "expected"),
    [
        (AutoresetMode.SAME_STEP, AutoresetMode.SAME_STEP),
        ("SameStep", AutoresetMode.SAME_STEP),
        ("same_step", AutoresetMode.SAME_STEP),
        ("NextStep", AutoresetMode.NEXT_STEP),
        ("NEXT_STEP", AutoresetMode.NEXT_STEP),
    ],
)
def test_autoreset_mode_spellings(given, expected):
    env = BatchedLidarRoom(2, autoreset_mode=given)
    assert env.autoreset_mode is expected
    assert env.metadata["autoreset_mode"] is expected
    # the class default is untouched by the instance's choice
    assert BatchedLidarRoom.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
