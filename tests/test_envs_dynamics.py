"""Each rule of the room against hand-computed values, through the single env's transition.

The single env's :meth:`transition` runs the exact code path of :meth:`step`
(``_advance``) with a given noise scale, so these tests pin the dynamics of
the reference implementation; ``test_envs_batched`` pins the torch one to it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import LidarRoomEnv
from envs.dynamics import (
    ACTUATOR_DIRECTIONS,
    RAY_DIRECTIONS,
    clip_to_room,
    effective_actuators,
    in_goal,
    lidar,
    potential,
)
from envs.room_config import RoomConfig

COS18 = math.cos(math.radians(18))
COS36 = math.cos(math.radians(36))


def pattern(*on: int) -> np.ndarray:
    """A bool actuator pattern with the listed actuators on."""
    a = np.zeros(50, dtype=bool)
    a[list(on)] = True
    return a


def quiet_env(**kwargs) -> LidarRoomEnv:
    return LidarRoomEnv(noise=0.0, **kwargs)


# ------------------------------------------------------------------ directions


def test_direction_tables_are_exact_on_the_axes():
    assert ACTUATOR_DIRECTIONS.shape == (50, 2)
    assert RAY_DIRECTIONS.shape == (20, 2)
    assert tuple(ACTUATOR_DIRECTIONS[0]) == (1.0, 0.0)
    assert tuple(ACTUATOR_DIRECTIONS[25]) == (-1.0, 0.0)
    assert tuple(RAY_DIRECTIONS[5]) == (0.0, 1.0)
    assert tuple(RAY_DIRECTIONS[15]) == (0.0, -1.0)
    # actuator 1 is at 2*pi/50 = 7.2 degrees
    assert ACTUATOR_DIRECTIONS[1] == pytest.approx(
        [math.cos(math.radians(7.2)), math.sin(math.radians(7.2))], abs=1e-15
    )
    np.testing.assert_allclose(np.linalg.norm(ACTUATOR_DIRECTIONS, axis=1), 1.0, atol=1e-15)


# ----------------------------------------------------------------------- LIDAR


def test_lidar_at_the_centre():
    obs = lidar(5.0, 5.0)
    assert obs.dtype == np.float32 and obs.shape == (20,)
    # axis rays: 5 to each wall
    for k in (0, 5, 10, 15):
        assert obs[k] == 5.0
    # ray 1 at 18 degrees meets the right wall: 5 / cos 18
    assert obs[1] == pytest.approx(5.0 / COS18, rel=1e-6)
    # ray 2 at 36 degrees: 5 / cos 36 (x wall first since cos 36 > sin 36)
    assert obs[2] == pytest.approx(5.0 / COS36, rel=1e-6)
    # symmetric room: ray k and ray 20 - k agree
    np.testing.assert_array_equal(obs[1:10], obs[19:10:-1])


def test_lidar_at_the_lower_left_corner():
    obs = lidar(0.0, 0.0)
    expected = np.zeros(20)
    expected[0] = 10.0  # along the bottom wall
    expected[5] = 10.0  # along the left wall
    expected[1] = 10.0 / COS18
    expected[2] = 10.0 / COS36
    expected[3] = 10.0 / COS36  # 54 degrees: y wall first, 10 / sin 54 = 10 / cos 36
    expected[4] = 10.0 / COS18  # 72 degrees: 10 / sin 72 = 10 / cos 18
    # every other ray points out of the room through a wall the agent is on: 0
    np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=0)


def test_lidar_on_a_wall_reads_zero_outwards():
    obs = lidar(10.0, 3.0)
    outward = [0, 1, 2, 3, 4, 16, 17, 18, 19]  # rays with a positive x component
    assert (obs[outward] == 0.0).all()
    assert obs[5] == pytest.approx(7.0)  # up to y = 10
    assert obs[10] == pytest.approx(10.0)  # left to x = 0
    assert obs[15] == pytest.approx(3.0)  # down to y = 0
    assert obs[6] == pytest.approx(7.0 / COS18, rel=1e-6)  # 108 degrees: y wall at 7 / sin 108


def test_lidar_bounds_over_the_room():
    grid = np.linspace(0.0, 10.0, 41)
    readings = np.array([lidar(x, y) for x in grid for y in grid])
    assert readings.min() >= 0.0
    # the longest reading is from a corner along 36 or 54 degrees: 10 / cos 36
    longest = 10.0 / COS36
    assert readings.max() == pytest.approx(longest, rel=1e-6)
    assert readings.max() < math.sqrt(200.0)


# ------------------------------------------------------------------- velocity


def test_modified_rule_on_a_hand_pattern():
    # on: 0, 1 (neighbours of each other), 3 (alone), 5, 6, 7 (a run), 10 (alone),
    # 49 (wraps around next to 0)
    active = pattern(0, 1, 3, 5, 6, 7, 10, 49)
    np.testing.assert_array_equal(effective_actuators(active, modified=False), active)
    np.testing.assert_array_equal(effective_actuators(active, modified=True), pattern(3, 10))
    # the ring wraps: 49 alone acts, 49 next to 0 does not
    np.testing.assert_array_equal(effective_actuators(pattern(49), True), pattern(49))
    np.testing.assert_array_equal(effective_actuators(pattern(48, 0), True), pattern(48, 0))
    np.testing.assert_array_equal(effective_actuators(pattern(49, 0), True), pattern())


def test_action_velocity_hand_values():
    orig, mod = LidarRoomEnv(), LidarRoomEnv(modified=True)
    np.testing.assert_allclose(orig.action_velocity(pattern(0)), [0.25, 0.0], atol=1e-15)
    np.testing.assert_allclose(mod.action_velocity(pattern(0)), [0.5, 0.0], atol=1e-15)
    # 0 and 25 cancel
    np.testing.assert_allclose(orig.action_velocity(pattern(0, 25)), [0.0, 0.0], atol=1e-15)
    # all on cancel in both tasks (in the modified one none acts)
    for env in (orig, mod):
        np.testing.assert_allclose(env.action_velocity(np.ones(50)), [0.0, 0.0], atol=1e-14)
    # modified: 0 and 1 suppress each other; 3 and 10 act at 0.5
    expected = 0.5 * (ACTUATOR_DIRECTIONS[3] + ACTUATOR_DIRECTIONS[10])
    np.testing.assert_allclose(mod.action_velocity(pattern(0, 1, 3, 10)), expected, atol=1e-15)
    # leading dimensions are kept
    assert orig.action_velocity(np.zeros((3, 4, 50))).shape == (3, 4, 2)


def test_best_patterns_reach_3_98():
    orig, mod = LidarRoomEnv(), LidarRoomEnv(modified=True)
    contiguous = pattern(*range(25))
    every_other = pattern(*range(0, 25, 2))  # 13 actuators on one side
    # |sum of 25 consecutive unit vectors| = 1 / sin(pi / 50), times 1/4
    assert np.linalg.norm(orig.action_velocity(contiguous)) == pytest.approx(
        0.25 / math.sin(math.pi / 50), abs=1e-12
    )
    assert np.linalg.norm(orig.action_velocity(contiguous)) == pytest.approx(3.98, abs=0.01)
    # 13 vectors 14.4 degrees apart: sin(13 * 2pi/50) / sin(2pi/50), times 1/2
    assert np.linalg.norm(mod.action_velocity(every_other)) == pytest.approx(
        0.5 * math.sin(13 * 2 * math.pi / 50) / math.sin(2 * math.pi / 50), abs=1e-12
    )
    assert np.linalg.norm(mod.action_velocity(every_other)) == pytest.approx(3.98, abs=0.01)
    # in the modified task the contiguous block does nothing: every actuator has a neighbour on
    np.testing.assert_allclose(mod.action_velocity(contiguous), [0.0, 0.0], atol=1e-15)


# ------------------------------------------------------------------- noise


def test_noise_scales_one_step_and_its_extremes():
    env = quiet_env()
    start = (2.0, 2.0)
    for scale, dx in ((0.9, 0.0225), (1.0, 0.025), (1.1, 0.0275)):
        nxt, *_ = env.transition(start, pattern(0), scale)
        assert nxt[0] - start[0] == pytest.approx(dx, abs=1e-15)
        assert nxt[1] == start[1]


def test_global_noise_draws_scales_in_bounds_and_reaches_both_ends():
    env = LidarRoomEnv(noise=0.1)
    env.reset(seed=3)
    scales = []
    for _ in range(2000):
        env.set_state({"positions": (2.0, 2.0)})
        env.step(pattern(0))  # speed 0.25 along +x: dx = 0.025 * scale
        x, y = env.positions
        scales.append((x - 2.0) / 0.025)
        assert y == 2.0  # a global factor keeps the direction
    scales = np.array(scales)
    assert scales.min() >= 0.9 - 1e-12 and scales.max() <= 1.1 + 1e-12
    # P(no draw within 0.005 of an end in 2000) = 0.975 ** 2000 ~ 1e-22
    assert scales.min() < 0.905 and scales.max() > 1.095
    assert scales.mean() == pytest.approx(1.0, abs=4 * 0.2 / math.sqrt(12 * 2000))


def test_actuator_noise_draws_one_factor_per_actuator():
    env = LidarRoomEnv(noise=0.1, noise_mode="actuator")
    env.reset(seed=4)
    u0, u12 = ACTUATOR_DIRECTIONS[0], ACTUATOR_DIRECTIONS[12]
    basis = 0.025 * np.stack([u0, u12], axis=1)  # displacement = basis @ (s0, s12)
    factors = []
    for _ in range(1000):
        env.set_state({"positions": (5.0, 2.0)})
        env.step(pattern(0, 12))
        factors.append(np.linalg.solve(basis, env.positions - (5.0, 2.0)))
    factors = np.array(factors)
    assert factors.min() >= 0.9 - 1e-9 and factors.max() <= 1.1 + 1e-9
    assert factors.min() < 0.905 and factors.max() > 1.095
    # independent factors: the two differ (a global factor would make them equal)
    assert np.abs(factors[:, 0] - factors[:, 1]).max() > 0.1
    assert abs(np.corrcoef(factors.T)[0, 1]) < 4 / math.sqrt(1000)


def test_per_actuator_scale_in_transition():
    env = quiet_env()
    scale = np.ones(50)
    scale[0] = 0.9
    scale[12] = 1.1
    nxt, *_ = env.transition((5.0, 2.0), pattern(0, 12), scale)
    expected = np.array([5.0, 2.0]) + 0.025 * (
        0.9 * ACTUATOR_DIRECTIONS[0] + 1.1 * ACTUATOR_DIRECTIONS[12]
    )
    np.testing.assert_allclose(nxt, expected, atol=1e-15)


def test_no_noise_is_deterministic_and_exact():
    env = quiet_env()
    env.reset(seed=0)
    env.set_state({"positions": (2.0, 2.0)})
    env.step(pattern(0))
    assert tuple(env.positions) == (2.0 + 0.025, 2.0)


# -------------------------------------------------------------------- goal


def test_goal_radius_inside_outside_boundary():
    assert in_goal(5.0, 5.0)
    assert in_goal(6.0, 5.0)  # distance exactly 1: terminal
    assert in_goal(5.0, 4.0)
    assert not in_goal(6.0 + 1e-9, 5.0)
    assert in_goal(5.7, 5.7)  # 0.49 + 0.49 = 0.98
    assert not in_goal(5.71, 5.71)  # 2 * 0.5041 = 1.0082
    env = quiet_env()
    for position, terminal in (((6.0, 5.0), True), ((6.000001, 5.0), False), ((4.5, 4.5), True)):
        _, _, _, terminated = env.transition(position, pattern(), 1.0)  # no actuator: stays
        assert terminated is terminal


def test_moving_into_the_goal_terminates():
    env = quiet_env()
    _, _, _, terminated = env.transition((6.02, 5.0), pattern(25), 1.0)  # to 5.995
    assert terminated
    _, _, _, terminated = env.transition((6.03, 5.0), pattern(25), 1.0)  # to 6.005
    assert not terminated


# ----------------------------------------------------------------- shaping


def test_shaping_reward_by_hand():
    # from (2, 6), actuator 0 moves to (2.025, 6); q = (3, 6), c = 0.01, gamma = 0.99
    # Phi(s) = -0.01 * 1 = -0.01; Phi(s') = -0.01 * 0.975^2 = -0.00950625
    # F = 0.99 * -0.00950625 + 0.01 = 0.0005888125
    env = quiet_env()
    nxt, _, reward, terminated = env.transition((2.0, 6.0), pattern(0), 1.0)
    np.testing.assert_allclose(nxt, [2.025, 6.0], atol=1e-15)
    assert not terminated
    assert reward == pytest.approx(0.0005888125, abs=1e-15)
    # other parameters: c = 0.5, gamma = 0.5, q = (2, 6.5)
    # Phi(s) = -0.5 * 0.25 = -0.125; Phi(s') = -0.5 * (0.025^2 + 0.25) = -0.1253125
    # F = 0.5 * -0.1253125 + 0.125 = 0.06234375
    env = quiet_env(shaping_scale=0.5, gamma=0.5, shaping_point=(2.0, 6.5))
    _, _, reward, _ = env.transition((2.0, 6.0), pattern(0), 1.0)
    assert reward == pytest.approx(0.06234375, abs=1e-15)
    # no shaping: reward 0 away from the goal
    _, _, reward, _ = quiet_env(shaping_scale=0.0).transition((2.0, 6.0), pattern(0), 1.0)
    assert reward == 0.0


def test_terminal_reward_by_hand():
    # from (6.02, 5), actuator 25 moves to (5.995, 5), inside the goal.
    # Phi(s) = -0.01 * (3.02^2 + 1^2) = -0.101204
    # zero terminal potential: r = 1 + 0 - Phi(s) = 1.101204
    _, _, reward, terminated = quiet_env().transition((6.02, 5.0), pattern(25), 1.0)
    assert terminated
    assert reward == pytest.approx(1.101204, abs=1e-12)
    # "state": Phi(s') = -0.01 * (2.995^2 + 1) = -0.09970025
    # r = 1 + 0.99 * -0.09970025 + 0.101204 = 1.0025007525
    env = quiet_env(terminal_potential="state")
    _, _, reward, terminated = env.transition((6.02, 5.0), pattern(25), 1.0)
    assert terminated
    assert reward == pytest.approx(1.0025007525, abs=1e-12)


def test_potential_function():
    cfg = RoomConfig()
    assert potential(3.0, 6.0, cfg) == 0.0
    assert potential(0.0, 2.0, cfg) == pytest.approx(-0.01 * (9 + 16))


def test_discounted_shaping_telescopes_to_minus_phi_start():
    # With Phi(terminal) = 0 the discounted shaping of an episode is -Phi(s0),
    # whatever the path: the optimal policies are unchanged.
    env = quiet_env()
    env.reset(seed=0)
    start = np.array([1.0, 8.5])
    env.set_state({"positions": start})
    rewards = []
    for _ in range(10_000):
        direction = np.array([5.0, 5.0]) - env.positions
        angle = math.atan2(direction[1], direction[0]) % (2 * math.pi)
        centre = round(angle / (2 * math.pi / 50)) % 50
        towards_goal = pattern(*[(centre + d) % 50 for d in range(-6, 7)])
        _, reward, terminated, _, _ = env.step(towards_goal)
        rewards.append(reward)
        if terminated:
            break
    assert terminated
    t = np.arange(len(rewards))
    shaping = np.array(rewards)
    shaping[-1] -= 1.0
    discounted = np.sum(0.99**t * shaping)
    assert discounted == pytest.approx(-potential(*start, RoomConfig()), abs=1e-12)


# ------------------------------------------------------------------- walls


def test_walls_clip_and_the_agent_slides():
    assert clip_to_room(10.3, 5.0) == (10.0, 5.0)
    assert clip_to_room(-0.2, 11.0) == (0.0, 10.0)
    env = quiet_env()
    # straight into the right wall: stops on it
    nxt, obs, _, _ = env.transition((9.99, 5.0), pattern(0), 1.0)
    np.testing.assert_array_equal(nxt, [10.0, 5.0])
    assert obs[0] == 0.0 and obs[10] == 10.0
    # at 43.2 degrees into the right wall: x stops, y keeps its share (slides)
    u6 = ACTUATOR_DIRECTIONS[6]
    nxt, _, _, _ = env.transition((9.99, 5.0), pattern(6), 1.0)
    np.testing.assert_allclose(nxt, [10.0, 5.0 + 0.025 * u6[1]], atol=1e-15)
    # into the top-right corner: both clipped
    nxt, obs, _, _ = env.transition((9.99, 9.99), pattern(6, 7), 1.0)
    np.testing.assert_array_equal(nxt, [10.0, 10.0])
    assert obs[10] == 10.0 and obs[15] == 10.0 and obs[0] == 0.0 and obs[5] == 0.0
    # into the bottom-left corner from (0, 0): stays
    nxt, _, _, _ = env.transition((0.0, 0.0), pattern(31), 1.0)  # 223.2 degrees
    np.testing.assert_array_equal(nxt, [0.0, 0.0])
