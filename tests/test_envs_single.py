"""The single room's Gymnasium behaviour: API, starts, seeding, state, action checks."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs import LidarRoomEnv
from envs.dynamics import in_goal, lidar


@pytest.mark.parametrize("env_id", ["LidarRoom-v0", "LidarRoomModified-v0"])
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_step_return_types():
    env = LidarRoomEnv()
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (20,) and info == {}
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.dtype == np.float32 and obs.shape == (20,)
    assert type(reward) is float
    assert terminated is False and truncated is False and set(info) == {"speed", "moved_speed"}
    assert type(info["speed"]) is float and type(info["moved_speed"]) is float
    assert obs in env.observation_space


def test_observation_is_lidar_of_the_position():
    env = LidarRoomEnv()
    env.reset(seed=2)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(obs, lidar(*env.positions))


def test_starts_are_uniform_in_the_room_outside_the_goal():
    env = LidarRoomEnv()
    starts = []
    env.reset(seed=5)
    for _ in range(4000):
        env.reset()
        starts.append(env.positions)
    starts = np.array(starts)
    assert starts.min() >= 0.0 and starts.max() <= 10.0
    assert not any(in_goal(x, y) for x, y in starts)
    # uniform: each quadrant holds a quarter (the goal is cut symmetrically)
    quadrant = (starts[:, 0] > 5).astype(int) * 2 + (starts[:, 1] > 5)
    counts = np.bincount(quadrant, minlength=4)
    assert np.all(np.abs(counts - 1000) < 4 * np.sqrt(1000 * 0.75))
    # uniform: the fraction within 2 of the goal, ring area 3*pi of 100 - pi
    near = np.hypot(*(starts - 5.0).T) <= 2.0
    p = 3 * np.pi / (100 - np.pi)
    assert abs(near.mean() - p) < 4 * np.sqrt(p * (1 - p) / len(starts))


def _trajectory(env, seed, steps=30):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    actions = np.random.default_rng(0).integers(0, 2, (steps, 50))
    for a in actions:
        obs, reward, terminated, _, _ = env.step(a)
        out.append(obs)
        out.append(np.float32([reward]))
        if terminated:
            break
    return np.concatenate(out)


def test_same_seed_same_trajectory():
    env = LidarRoomEnv()
    first = _trajectory(env, seed=42)
    second = _trajectory(env, seed=42)
    other = _trajectory(env, seed=43)
    np.testing.assert_array_equal(first, second)
    assert first.shape != other.shape or not np.array_equal(first, other)
    np.testing.assert_array_equal(first, _trajectory(LidarRoomEnv(), seed=42))


def test_get_set_state_resumes_exactly():
    env = LidarRoomEnv(noise_mode="actuator")
    env.reset(seed=7)
    actions = np.random.default_rng(1).integers(0, 2, (40, 50))
    for a in actions[:10]:
        env.step(a)
    state = env.get_state()
    assert set(state) == {"positions", "rng_state", "episode_steps", "needs_reset"}
    assert state["episode_steps"] == 10 and state["needs_reset"] is False
    first = [env.step(a)[:2] for a in actions[10:]]
    other = LidarRoomEnv(noise_mode="actuator")
    other.set_state(state)
    second = [other.step(a)[:2] for a in actions[10:]]
    for (o1, r1), (o2, r2) in zip(first, second, strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
    assert other.episode_steps == 40
    # the returned state is a snapshot: stepping does not change it
    assert state["episode_steps"] == 10


def test_set_state_positions_only_places_the_agent():
    env = LidarRoomEnv()
    env.set_state({"positions": np.array([1.0, 2.0])})  # no reset needed
    np.testing.assert_array_equal(env.positions, [1.0, 2.0])
    env.step(np.zeros(50))
    assert env.episode_steps == 1


@pytest.mark.parametrize(
    "state",
    [
        {"position": (1.0, 2.0)},
        {"positions": (1.0, 2.0, 3.0)},
        {"positions": (11.0, 2.0)},
        {"positions": (np.nan, 2.0)},
        {"episode_steps": -1},
        {"episode_steps": 1.5},
        {"needs_reset": "no"},
        {"rng_state": {"bit_generator": "nonsense"}},
    ],
)
def test_set_state_rejects_bad_states(state):
    env = LidarRoomEnv()
    env.reset(seed=0)
    before = env.get_state()
    with pytest.raises(ValueError):
        env.set_state(state)
    after = env.get_state()
    np.testing.assert_array_equal(before["positions"], after["positions"])
    assert before["rng_state"] == after["rng_state"]


def test_step_before_reset_and_after_termination_raises():
    env = LidarRoomEnv(noise=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(50))
    env.reset(seed=0)
    env.set_state({"positions": (6.02, 5.0)})
    a = np.zeros(50)
    a[25] = 1
    _, _, terminated, _, _ = env.step(a)
    assert terminated
    assert env.get_state()["needs_reset"] is True
    with pytest.raises(RuntimeError, match="termination"):
        env.step(a)
    env.reset()
    env.step(a)


@pytest.mark.parametrize(
    "dtype", [bool, np.uint8, np.int8, np.int32, np.int64, np.float16, np.float32, np.float64]
)
def test_every_numeric_dtype_gives_the_same_step(dtype):
    pattern = np.random.default_rng(3).integers(0, 2, 50)
    results = []
    for action in (pattern.astype(bool), pattern.astype(dtype), pattern.tolist()):
        env = LidarRoomEnv()
        env.reset(seed=11)
        results.append(env.step(action))
    for obs, reward, *_ in results[1:]:
        np.testing.assert_array_equal(obs, results[0][0])
        assert reward == results[0][1]


@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (np.zeros(49), ValueError, r"shape \(50,\)"),
        (np.zeros((1, 50)), ValueError, r"shape \(50,\)"),
        (np.zeros(()), ValueError, r"shape \(50,\)"),
        (np.full(50, 2), ValueError, "only 0 and 1"),
        (np.full(50, -1, dtype=np.int8), ValueError, "only 0 and 1"),
        (np.full(50, 0.5), ValueError, "only 0 and 1"),
        (np.r_[np.zeros(49), np.nan], ValueError, "only 0 and 1"),
        (np.r_[np.zeros(49), 1 + 1e-12], ValueError, "only 0 and 1"),
        (np.full(50, "1"), TypeError, "dtype"),
        (np.zeros(50, dtype=complex), TypeError, "dtype"),
        ([[0, 1], [0]], TypeError, "0/1 array"),
        (None, TypeError, "dtype"),
    ],
)
def test_bad_actions_raise_clearly(action, error, match):
    env = LidarRoomEnv()
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(action)
    with pytest.raises(error):
        env.transition((1.0, 1.0), action, 1.0)


def test_bad_transition_arguments_raise():
    env = LidarRoomEnv()
    with pytest.raises(ValueError, match="position"):
        env.transition((1.0, 12.0), np.zeros(50))
    with pytest.raises(ValueError, match="scale"):
        env.transition((1.0, 1.0), np.zeros(50), np.ones(49))
    with pytest.raises(ValueError, match="scale"):
        env.transition((1.0, 1.0), np.zeros(50), float("inf"))


def test_transition_is_pure_and_matches_step():
    env = LidarRoomEnv(noise=0.0)
    env.reset(seed=9)
    before = env.get_state()
    a = np.random.default_rng(4).integers(0, 2, 50)
    nxt, obs, reward, terminated = env.transition(before["positions"], a)
    after = env.get_state()
    np.testing.assert_array_equal(before["positions"], after["positions"])
    assert before["rng_state"] == after["rng_state"]
    obs2, reward2, terminated2, _, _ = env.step(a)
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_array_equal(nxt, env.positions)
    assert (reward, terminated) == (reward2, terminated2)


def test_reset_rejects_unknown_options():
    with pytest.raises(ValueError, match="options"):
        LidarRoomEnv().reset(options={"start": (1, 1)})


def test_positions_before_reset_raise():
    with pytest.raises(RuntimeError, match="reset"):
        LidarRoomEnv().positions  # noqa: B018
