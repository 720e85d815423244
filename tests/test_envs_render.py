"""rgb_array rendering: what is drawn where, for both environments."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs import BatchedLidarRoom, LidarRoomEnv
from envs import render as R
from envs.dynamics import ACTUATOR_DIRECTIONS


def pixel(frame: np.ndarray, x: float, y: float) -> tuple[int, ...]:
    """The colour at room point (x, y) of a default-size frame."""
    canvas = R._Canvas(frame)
    col, row = canvas.to_pixel(x, y)
    return tuple(frame[round(row), round(col)].tolist())


def frame_of(position, active=None, modified=False):
    env = LidarRoomEnv(render_mode="rgb_array", noise=0.0, modified=modified)
    env.reset(seed=0)
    env.set_state({"positions": position})
    if active is not None:
        env.step(active)
    return env.render(), env.positions


def test_frame_layout_and_static_features():
    frame, _ = frame_of((8.0, 2.0))
    assert frame.shape == (R.RENDER_SIZE, R.RENDER_SIZE, 3) and frame.dtype == np.uint8
    assert pixel(frame, 5.0, 5.0) == R._GOAL  # goal centre
    assert pixel(frame, 5.0, 5.9) == R._GOAL  # inside radius 1
    assert pixel(frame, 5.0, 6.3) == R._FLOOR  # outside it
    assert pixel(frame, 0.0, 5.0) == R._WALL and pixel(frame, 10.0, 7.5) == R._WALL
    canvas = R._Canvas(frame)
    col, row = canvas.to_pixel(3.0, 6.0)  # shaping point: a red ring 3 to 6 pixels out
    assert tuple(frame[round(row), round(col) + 5]) == R._SHAPING
    assert pixel(frame, 3.0, 6.0) == R._FLOOR  # hollow centre
    assert pixel(frame, 8.0, 2.0) == R._AGENT
    # y points up: a point near the top wall is drawn in the upper rows
    assert canvas.to_pixel(0.0, 9.0)[1] < canvas.to_pixel(0.0, 1.0)[1]


def test_lidar_rays_are_drawn_to_the_walls():
    frame, _ = frame_of((8.0, 2.0))
    # ray 10 points left along y = 2: drawn between agent and wall
    for x in (1.0, 3.0, 6.5):
        assert pixel(frame, x, 2.0) == R._RAY
    # ray 5 points up along x = 8
    assert pixel(frame, 8.0, 7.0) == R._RAY
    # no ray passes far from the agent's rays, e.g. just above the goal disc
    assert pixel(frame, 5.0, 6.3) == R._FLOOR


def test_active_actuators_are_highlighted():
    a = np.zeros(50, dtype=bool)
    a[0] = True  # spoke pointing right
    frame, (x, y) = frame_of((3.0, 2.0), a)
    assert pixel(frame, x + 0.4, y) == R._SPOKE_ON
    assert pixel(frame, x - 0.4, y) == R._SPOKE_OFF  # actuator 25, off
    # modified task: 0 and 1 on suppress each other (pale); 10 alone acts
    a = np.zeros(50, dtype=bool)
    a[[0, 1, 10]] = True
    frame, (x, y) = frame_of((3.0, 2.0), a, modified=True)
    assert pixel(frame, x + 0.45, y) == R._SPOKE_SUPPRESSED
    u = ACTUATOR_DIRECTIONS[10]
    assert pixel(frame, x + 0.4 * u[0], y + 0.4 * u[1]) == R._SPOKE_ON


def test_frames_are_new_arrays():
    env = LidarRoomEnv(render_mode="rgb_array")
    env.reset(seed=0)
    f1 = env.render()
    f1[:] = 0
    assert env.render().max() == 255


def test_no_render_mode_warns_and_returns_none():
    env = LidarRoomEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render mode"):
        assert env.render() is None
    vec = BatchedLidarRoom(2)
    vec.reset(seed=0)
    with pytest.warns(UserWarning, match="render mode"):
        assert vec.render() is None


def test_batched_render_draws_the_chosen_room():
    vec = BatchedLidarRoom(3, render_mode="rgb_array", noise=0.0)
    vec.reset(seed=0)
    vec.set_state({"positions": torch.tensor([[2.0, 2.0], [8.0, 8.0], [2.0, 8.0]])})
    a = torch.zeros(3, 50)
    a[1, 0] = 1
    vec.step(a)
    frame0, frame1 = vec.render(), vec.render(index=1)
    assert frame0.shape == (R.RENDER_SIZE, R.RENDER_SIZE, 3) and frame0.dtype == np.uint8
    assert pixel(frame0, 2.0, 2.0) == R._AGENT and pixel(frame0, 8.025, 8.0) != R._AGENT
    assert pixel(frame1, 8.025, 8.0) == R._AGENT
    assert pixel(frame1, 8.025 + 0.4, 8.0) == R._SPOKE_ON
    single = LidarRoomEnv(render_mode="rgb_array", noise=0.0)
    single.set_state({"positions": (8.0, 8.0)})
    single.step(a[1].numpy())
    # same drawing code: the frames agree up to float32 rounding of the position
    assert np.mean(single.render() != frame1) < 0.001
    with pytest.raises(ValueError, match="index"):
        vec.render(index=3)


def test_small_canvas_is_refused():
    with pytest.raises(ValueError, match="size"):
        R.render_frame((1.0, 1.0), LidarRoomEnv().config, size=10)
