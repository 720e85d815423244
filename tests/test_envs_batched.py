"""The batched rooms: agreement with the single room, autoreset, make_vec, checks, state.

Every test runs on both backends of :class:`envs.BatchedLidarRoom` (the
fixture below): the torch step, and the C step that ``backend="auto"``
takes on the CPU (tests/test_envs_native.py holds the two bit-identical).
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401  (registers the ids)
from envs import BatchedLidarRoom, LidarRoomEnv
from envs.batched_room import pairwise_sum
from envs.dynamics import in_goal, lidar

SAME, NEXT = AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP


@pytest.fixture(autouse=True, params=["native", "torch"])
def backend(request, monkeypatch):
    """Rooms built with the default ``backend="auto"`` take this backend."""
    from envs import native_room

    if request.param == "torch":
        monkeypatch.setattr(native_room, "library", lambda: None)
    elif native_room.library() is None:
        pytest.skip(f"the C room step is unavailable: {native_room.failure()}")
    return request.param


SPEEDS = {"speed", "moved_speed"}  # in every step's info
TOL = 1e-5
GOAL = np.array([5.0, 5.0])


def towards(position: np.ndarray, modified: bool) -> np.ndarray:
    """A fast pattern heading from ``position`` to the goal (13 actuators around the heading)."""
    d = GOAL - position
    centre = round(math.atan2(d[1], d[0]) / (2 * math.pi / 50)) % 50
    offsets = range(-12, 13, 2) if modified else range(-6, 7)
    a = np.zeros(50, dtype=bool)
    a[[(centre + k) % 50 for k in offsets]] = True
    return a


def sample_cases(m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions all over the room, at the goal's edge and on walls/corners, with actions."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 10, (m, 2))
    k = m // 4
    angle = rng.uniform(0, 2 * math.pi, k)  # a ring around the goal's edge
    radius = rng.uniform(0.9, 1.4, k)
    pos[:k] = GOAL + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    edge = pos[k : 2 * k]  # a view: near or on walls and corners
    snap = rng.random(edge.shape) < 0.5
    edge[snap] = rng.choice([0.0, 0.01, 9.99, 10.0], size=int(snap.sum()))
    pos = np.clip(pos, 0, 10)
    actions = rng.random((m, 50)) < rng.uniform(0.05, 0.6, (m, 1))
    actions[: k // 2] = [towards(p, False) for p in pos[: k // 2]]
    actions[k // 2 : k] = [towards(p, True) for p in pos[k // 2 : k]]
    return pos, actions


def pair(**kwargs) -> tuple[LidarRoomEnv, BatchedLidarRoom]:
    n = kwargs.pop("num_envs", 1)
    return LidarRoomEnv(**kwargs), BatchedLidarRoom(n, **kwargs)


# ------------------------------------------------------------------ agreement


@pytest.mark.parametrize("terminal_potential", ["zero", "state"])
@pytest.mark.parametrize("noise_mode", ["global", "actuator"])
@pytest.mark.parametrize("modified", [False, True])
def test_transition_agrees_with_single_env(modified, noise_mode, terminal_potential):
    single, batched = pair(
        modified=modified, noise_mode=noise_mode, terminal_potential=terminal_potential
    )
    m = 600
    pos, actions = sample_cases(m, seed=int(modified) + 2 * (noise_mode == "actuator"))
    rng = np.random.default_rng(5)
    shape = (m, 50) if noise_mode == "actuator" else (m,)
    scales = rng.uniform(0.9, 1.1, shape).astype(np.float32)
    pos32 = pos.astype(np.float32)
    nxt, obs, reward, terminated = batched.transition(
        torch.from_numpy(pos32), torch.from_numpy(actions), torch.from_numpy(scales)
    )
    assert nxt.dtype == torch.float32 and obs.dtype == torch.float32
    assert reward.dtype == torch.float32 and terminated.dtype == torch.bool
    n_terminal = 0
    for i in range(m):
        s_nxt, s_obs, s_reward, s_term = single.transition(
            pos32[i].astype(np.float64), actions[i], scales[i].astype(np.float64)
        )
        np.testing.assert_allclose(nxt[i].numpy(), s_nxt, atol=TOL, rtol=0)
        np.testing.assert_allclose(obs[i].numpy(), s_obs, atol=TOL, rtol=0)
        assert abs(float(reward[i]) - s_reward) < TOL
        on_edge = abs(np.hypot(*(s_nxt - GOAL)) - 1.0) < 1e-5  # float32 may round either way
        assert bool(terminated[i]) == s_term or on_edge
        n_terminal += s_term
    assert 30 < n_terminal < m - 30  # both outcomes were exercised


@pytest.mark.parametrize("mode", [SAME, NEXT])
@pytest.mark.parametrize("modified", [False, True])
def test_step_agrees_with_single_env_step_by_step(modified, mode):
    # Noise-free rooms driven towards the goal, so that many terminate and
    # restart; each step is replayed on a single env placed where the room was.
    n = 48
    batched = BatchedLidarRoom(n, modified=modified, noise=0.0, autoreset_mode=mode)
    single = LidarRoomEnv(modified=modified, noise=0.0)
    batched.reset(seed=1)
    rng = np.random.default_rng(2)
    ended = 0
    frozen = np.zeros(n, dtype=bool)
    for _ in range(60):
        before = batched.positions.numpy().astype(np.float64)
        actions = rng.random((n, 50)) < 0.3
        actions[: n // 2] = [towards(p, modified) for p in before[: n // 2]]
        obs, reward, terminated, truncated, info = batched.step(torch.from_numpy(actions))
        after = batched.positions.numpy()
        final_obs = info.get("final_obs", obs).numpy()
        assert not truncated.any()
        for i in range(n):
            if frozen[i]:  # NEXT_STEP: restarted this step, action ignored
                assert float(reward[i]) == 0.0 and not terminated[i]
                assert not in_goal(*after[i])
                np.testing.assert_allclose(obs[i].numpy(), lidar(*after[i]), atol=TOL)
                continue
            single.set_state({"positions": before[i]})
            s_obs, s_reward, s_term, _, _ = single.step(actions[i])
            assert bool(terminated[i]) == s_term
            assert abs(float(reward[i]) - s_reward) < TOL
            if s_term and mode is SAME:
                np.testing.assert_allclose(final_obs[i], s_obs, atol=TOL)
                assert bool(info["_final_obs"][i])
                assert not in_goal(*after[i])  # already restarted
                np.testing.assert_allclose(obs[i].numpy(), lidar(*after[i]), atol=TOL)
            else:
                np.testing.assert_allclose(obs[i].numpy(), s_obs, atol=TOL)
                np.testing.assert_allclose(after[i], single.positions, atol=TOL)
        ended += int(terminated.sum())
        frozen = terminated.numpy() if mode is NEXT else frozen
    assert ended > n // 2


def test_noisy_displacement_sums_its_terms_in_a_fixed_pairwise_order():
    # one float32 rounding per addition, term j + term j + 32, then halves again;
    # a sum in index order (what a matrix product may do) rounds differently
    g = torch.Generator().manual_seed(0)
    terms = torch.randn(200, 50, 2, generator=g) * torch.logspace(-4, 4, 50).view(1, 50, 1)
    expected = np.zeros((200, 64, 2), dtype=np.float32)
    expected[:, :50] = terms.numpy()
    for width in (32, 16, 8, 4, 2, 1):
        expected = expected[:, :width] + expected[:, width : 2 * width]
    got = pairwise_sum(terms)
    assert got.dtype == torch.float32 and got.shape == (200, 2)
    assert np.array_equal(got.numpy(), expected[:, 0])
    in_order = np.zeros((200, 2), dtype=np.float32)
    for j in range(50):
        in_order = in_order + terms[:, j].numpy()
    assert not np.array_equal(got.numpy(), in_order)  # the order is the tree's


@pytest.mark.parametrize("noise_mode", ["global", "actuator"])
def test_noisy_step_is_the_transition_with_the_drawn_scales(noise_mode):
    # step() draws the scales as one uniform_ on a [N, 1] or [N, 50] tensor from
    # the env's generator: replaying that draw reproduces the step exactly.
    n = 64
    single = LidarRoomEnv(noise_mode=noise_mode)
    batched = BatchedLidarRoom(n, noise_mode=noise_mode, autoreset_mode=SAME)
    batched.reset(seed=3)
    actions = torch.rand(n, 50, generator=torch.Generator().manual_seed(0)) < 0.3
    replay = torch.Generator()
    replay.set_state(batched.get_state()["rng_state"])
    scales = torch.empty(n, 50 if noise_mode == "actuator" else 1).uniform_(
        0.9, 1.1, generator=replay
    )
    before = batched.positions
    obs, reward, _, _, _ = batched.step(actions)
    assert scales.min() >= 0.9 and scales.max() <= 1.1
    _, t_obs, t_reward, _ = batched.transition(before, actions, scales)
    torch.testing.assert_close(obs, t_obs, atol=0, rtol=0)
    torch.testing.assert_close(reward, t_reward, atol=0, rtol=0)
    for i in range(0, n, 7):
        s_scale = scales[i, 0].item() if noise_mode == "global" else scales[i].double().numpy()
        _, s_obs, s_reward, _ = single.transition(
            before[i].double().numpy(), actions[i].numpy(), s_scale
        )
        np.testing.assert_allclose(obs[i].numpy(), s_obs, atol=TOL)
        assert abs(float(reward[i]) - s_reward) < TOL


def test_action_velocity_agrees_with_single_env():
    for modified in (False, True):
        single, batched = pair(modified=modified)
        patterns = np.random.default_rng(0).random((256, 50)) < 0.4
        np.testing.assert_allclose(
            batched.action_velocity(torch.from_numpy(patterns)).numpy(),
            single.action_velocity(patterns),
            atol=1e-6,
        )
        assert batched.action_velocity(np.zeros((2, 3, 50), dtype=np.uint8)).shape == (2, 3, 2)
    every_other = torch.zeros(50)
    every_other[0:25:2] = 1
    speed = BatchedLidarRoom(1, modified=True).action_velocity(every_other).norm()
    assert speed.item() == pytest.approx(3.98, abs=0.01)


# ------------------------------------------------------------------ autoreset


def _three_rooms(mode, **kwargs):
    """Room 0 steps into the goal, room 1 moves freely, room 2 slides along a wall."""
    env = BatchedLidarRoom(3, noise=0.0, autoreset_mode=mode, **kwargs)
    env.reset(seed=0)
    env.set_state({"positions": [[6.02, 5.0], [2.0, 6.0], [9.99, 5.0]]})
    a = torch.zeros(3, 50)
    a[0, 25] = a[1, 0] = a[2, 0] = 1
    return env, a


def test_same_step_autoreset():
    env, a = _three_rooms(SAME)
    obs, reward, terminated, truncated, info = env.step(a)
    assert terminated.tolist() == [True, False, False]
    assert truncated.tolist() == [False, False, False]
    # rewards by hand (see test_envs_dynamics): 1 - Phi(6.02, 5); shaping of 2 -> 2.025
    assert reward[0].item() == pytest.approx(1.101204, abs=1e-5)
    assert reward[1].item() == pytest.approx(0.0005888125, abs=1e-6)
    assert set(info) == {"final_obs", "_final_obs", "final_episode_steps"} | SPEEDS
    assert info["_final_obs"].tolist() == [True, False, False]
    np.testing.assert_allclose(info["final_obs"][0].numpy(), lidar(5.995, 5.0), atol=TOL)
    torch.testing.assert_close(info["final_obs"][1:], obs[1:])
    assert info["final_episode_steps"].tolist() == [1, 0, 0]
    pos = env.positions.numpy()
    assert not in_goal(*pos[0])  # a new episode has started in room 0 ...
    np.testing.assert_allclose(obs[0].numpy(), lidar(*pos[0]), atol=TOL)  # ... and obs is its first
    np.testing.assert_allclose(pos[1:], [[2.025, 6.0], [10.0, 5.0]], atol=TOL)
    assert env.episode_steps.tolist() == [0, 1, 1]
    assert env.get_state()["needs_reset"].tolist() == [False, False, False]
    # the next step is an ordinary one, with only the speeds in info
    obs2, reward2, terminated2, _, info2 = env.step(torch.zeros(3, 50))
    assert set(info2) == SPEEDS and not terminated2.any()
    assert info2["speed"].tolist() == [0, 0, 0] and info2["moved_speed"].tolist() == [0, 0, 0]
    torch.testing.assert_close(obs2[0], obs[0])  # no actuator on: room 0 stays at its start
    assert env.episode_steps.tolist() == [1, 2, 2]


def test_next_step_autoreset():
    env, a = _three_rooms(NEXT)
    obs, reward, terminated, _, info = env.step(a)
    assert terminated.tolist() == [True, False, False] and set(info) == SPEEDS
    np.testing.assert_allclose(obs[0].numpy(), lidar(5.995, 5.0), atol=TOL)  # terminal obs
    np.testing.assert_allclose(env.positions[0].numpy(), [5.995, 5.0], atol=TOL)
    assert env.get_state()["needs_reset"].tolist() == [True, False, False]
    checkpoint = env.get_state()
    terminated.zero_()  # the caller's tensors are theirs: this must not cancel the restart

    obs, reward, terminated, truncated, info = env.step(a)
    pos = env.positions.numpy()
    assert reward[0].item() == 0.0 and not terminated[0] and not truncated[0]
    assert not in_goal(*pos[0])
    np.testing.assert_allclose(obs[0].numpy(), lidar(*pos[0]), atol=TOL)
    np.testing.assert_allclose(pos[1:], [[2.05, 6.0], [10.0, 5.0]], atol=TOL)  # others moved on
    assert env.episode_steps.tolist() == [0, 2, 2] and set(info) == SPEEDS
    # the restarting room did not move and its (ignored) action commanded nothing
    assert info["speed"][0].item() == 0 and info["moved_speed"][0].item() == 0
    assert info["moved_speed"][1].item() == pytest.approx(0.25, abs=1e-5)
    # the restarted room ignored its action: another action gives the same start
    env.set_state(checkpoint)
    other = a.clone()
    other[0] = 0
    other[0, :25] = 1
    env.step(other)
    np.testing.assert_array_equal(env.positions[0].numpy(), pos[0])


@pytest.mark.parametrize("mode", [SAME, NEXT])
def test_info_speeds_commanded_and_moved_by_hand(mode):
    """Three rooms, one actuator each at speed 1/4, no noise: commanded 0.25 everywhere;
    moved |p' - p| / 0.1: 0.25 into the goal and in free space, 0.1 into the wall at x = 10."""
    env, a = _three_rooms(mode)
    _, _, _, _, info = env.step(a)
    assert info["speed"].dtype == torch.float32 and info["speed"].shape == (3,)
    np.testing.assert_allclose(info["speed"].numpy(), [0.25, 0.25, 0.25], atol=1e-6)
    np.testing.assert_allclose(info["moved_speed"].numpy(), [0.25, 0.25, 0.1], atol=1e-5)
    # the commanded speed is action_velocity's norm, bit for bit
    torch.testing.assert_close(info["speed"], env.action_velocity(a).norm(dim=-1), rtol=0, atol=0)


def test_info_moved_speed_includes_the_noise():
    """Global noise scales the velocity by s in [0.9, 1.1]: moved = s * commanded."""
    env = BatchedLidarRoom(64, noise=0.1)
    env.reset(seed=3)
    env.set_state({"positions": np.full((64, 2), 2.0)})
    a = torch.zeros(64, 50)
    a[:, :5] = 1
    _, _, _, _, info = env.step(a)
    ratio = (info["moved_speed"] / info["speed"]).numpy()
    assert ratio.min() >= 0.9 - 1e-5 and ratio.max() <= 1.1 + 1e-5
    assert ratio.std() > 0.02  # the factors differ between rooms: the noise is in it


def test_info_speeds_agree_with_the_single_room():
    single, batched = LidarRoomEnv(noise=0.0), BatchedLidarRoom(1, noise=0.0, modified=False)
    single.reset(seed=0)
    batched.reset(seed=0)
    rng = np.random.default_rng(5)
    for position in ([9.95, 3.0], [4.0, 0.02], [2.0, 8.0]):
        single.set_state({"positions": np.array(position)})
        batched.set_state({"positions": np.array([position])})
        a = rng.integers(0, 2, 50)
        _, _, _, _, info_s = single.step(a)
        _, _, _, _, info_b = batched.step(torch.tensor(a[None]))
        for key in SPEEDS:
            assert info_b[key][0].item() == pytest.approx(info_s[key], abs=1e-5), key


@pytest.mark.parametrize("mode", [SAME, NEXT])
def test_truncation_by_max_episode_steps(mode):
    env, _ = _three_rooms(mode, max_episode_steps=3)
    still = torch.zeros(3, 50)
    env.set_state({"positions": [[1.0, 1.0], [2.0, 2.0], [8.0, 8.0]]})
    for _ in range(2):
        _, _, terminated, truncated, info = env.step(still)
        assert not truncated.any() and not terminated.any() and set(info) == SPEEDS
    obs, _, terminated, truncated, info = env.step(still)
    assert truncated.all() and not terminated.any()
    if mode is SAME:
        assert info["final_episode_steps"].tolist() == [3, 3, 3]
        np.testing.assert_allclose(info["final_obs"][2].numpy(), lidar(8.0, 8.0), atol=TOL)
        assert env.episode_steps.tolist() == [0, 0, 0]
    else:
        np.testing.assert_allclose(obs[2].numpy(), lidar(8.0, 8.0), atol=TOL)
        _, reward, _, truncated, _ = env.step(still)
        assert not truncated.any() and (reward == 0).all()
        assert env.episode_steps.tolist() == [0, 0, 0]
    assert not np.allclose(env.positions[2].numpy(), [8.0, 8.0])  # restarted


def test_reset_mask_restarts_only_the_chosen_rooms():
    env = BatchedLidarRoom(4)
    env.reset(seed=0)
    for _ in range(3):
        env.step(torch.ones(4, 50))
    before = env.positions
    obs, info = env.reset(options={"reset_mask": torch.tensor([False, True, False, False])})
    after = env.positions
    torch.testing.assert_close(after[[0, 2, 3]], before[[0, 2, 3]])
    assert not torch.equal(after[1], before[1])
    assert env.episode_steps.tolist() == [3, 0, 3, 3]
    np.testing.assert_allclose(obs.numpy(), np.stack([lidar(*p) for p in after.numpy()]), atol=TOL)
    for bad in (torch.tensor([1, 0, 0, 0]), torch.zeros(3, dtype=torch.bool), [True] * 4):
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": bad})
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"positions": before})


# ------------------------------------------------------------------- make_vec


@pytest.mark.parametrize(
    ("env_id", "modified"), [("LidarRoom-v0", False), ("LidarRoomModified-v0", True)]
)
def test_make_vec_vector_entry_point(env_id, modified):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make_vec(
            env_id,
            num_envs=5,
            vectorization_mode="vector_entry_point",
            device="cpu",
            autoreset_mode=SAME,
        )
    assert isinstance(env.unwrapped, BatchedLidarRoom)
    assert env.num_envs == 5 and env.config.modified is modified
    assert env.metadata["autoreset_mode"] is SAME
    assert env.single_action_space == gym.spaces.MultiBinary(50)
    assert env.observation_space.shape == (5, 20)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5, 20) and obs.device.type == "cpu"
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert obs.shape == (5, 20) and reward.shape == terminated.shape == truncated.shape == (5,)
    # without a mode, make_vec prefers the vector entry point too
    assert isinstance(gym.make_vec(env_id, num_envs=2), BatchedLidarRoom)


def test_make_vec_sync_mode_wraps_single_envs():
    env = gym.make_vec("LidarRoom-v0", num_envs=2, vectorization_mode="sync")
    obs, _ = env.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.shape == (2, 20)
    env.step(env.action_space.sample())


# ----------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("actions", "error", "match"),
    [
        (torch.zeros(4, 49), ValueError, r"shape \(4, 50\)"),
        (torch.zeros(5, 50), ValueError, r"shape \(4, 50\)"),
        (torch.zeros(50), ValueError, r"shape \(4, 50\)"),
        (torch.zeros(4, 50, 1), ValueError, r"shape \(4, 50\)"),
        (torch.full((4, 50), 2), ValueError, "only 0 and 1"),
        (torch.full((4, 50), -1, dtype=torch.int8), ValueError, "only 0 and 1"),
        (torch.full((4, 50), 0.5), ValueError, "only 0 and 1"),
        (torch.full((4, 50), math.nan), ValueError, "only 0 and 1"),
        (torch.full((4, 50), 1 + 1e-12, dtype=torch.float64), ValueError, "only 0 and 1"),
        (np.full((4, 50), 3, dtype=np.uint8), ValueError, "only 0 and 1"),
        (torch.zeros(4, 50, dtype=torch.complex64), TypeError, "dtype"),
        (np.zeros((4, 50), dtype=object), TypeError, "dtype"),
        ([[0] * 50] * 4, TypeError, "torch.Tensor or numpy.ndarray"),
    ],
)
def test_bad_actions_raise_clearly(actions, error, match):
    env = BatchedLidarRoom(4)
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(actions)


def test_validate_false_skips_only_the_value_check():
    env = BatchedLidarRoom(4, validate=False)
    env.reset(seed=0)
    env.step(torch.full((4, 50), 0.5))  # not checked (documented)
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(4, 49))
    with pytest.raises(TypeError, match="dtype"):
        env.step(torch.zeros(4, 50, dtype=torch.complex64))


def test_every_action_type_gives_the_same_step():
    pattern = torch.rand(6, 50, generator=torch.Generator().manual_seed(1)) < 0.5
    inputs = [pattern, pattern.numpy()] + [
        pattern.to(dt)
        for dt in (
            torch.uint8,
            torch.int8,
            torch.int64,
            torch.float16,
            torch.float32,
            torch.float64,
        )
    ]
    inputs.append(pattern.numpy().astype(np.int32))
    outputs = []
    for actions in inputs:
        env = BatchedLidarRoom(6)
        env.reset(seed=2)
        outputs.append(env.step(actions)[:2])
    for obs, reward in outputs[1:]:
        torch.testing.assert_close(obs, outputs[0][0], atol=0, rtol=0)
        torch.testing.assert_close(reward, outputs[0][1], atol=0, rtol=0)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        BatchedLidarRoom(2).step(torch.zeros(2, 50))


def test_bad_transition_and_state_arguments():
    env = BatchedLidarRoom(2)
    env.reset(seed=0)
    a = torch.zeros(2, 50)
    with pytest.raises(ValueError, match="positions"):
        env.transition(torch.tensor([[1.0, 1.0], [1.0, 10.5]]), a)
    with pytest.raises(ValueError, match="positions"):
        env.transition(torch.ones(2, 3), a)
    with pytest.raises(ValueError, match="actions"):
        env.transition(torch.ones(3, 2), a)
    with pytest.raises(ValueError, match="scales"):
        env.transition(torch.ones(2, 2), a, torch.ones(2, 7))
    with pytest.raises(ValueError, match="scales"):
        env.transition(torch.ones(2, 2), a, torch.tensor([1.0, math.inf]))
    before = env.get_state()
    for state, match in (
        ({"positionz": torch.ones(2, 2)}, "unknown state keys"),
        ({"positions": torch.ones(3, 2)}, "positions"),
        ({"positions": torch.full((2, 2), -1.0)}, "positions"),
        ({"episode_steps": torch.tensor([1, -1])}, "episode_steps"),
        ({"episode_steps": torch.tensor([1.0, 2.0])}, "episode_steps"),
        ({"needs_reset": torch.tensor([1, 0])}, "needs_reset"),
        ({"rng_state": torch.zeros(3)}, "rng_state"),
        ({"rng_state": torch.zeros(3, dtype=torch.uint8)}, "rng_state"),
    ):
        with pytest.raises(ValueError, match=match):
            env.set_state(state)
    after = env.get_state()
    torch.testing.assert_close(before["positions"], after["positions"])
    assert torch.equal(before["rng_state"], after["rng_state"])
    # restarts can only be pending in NEXT_STEP mode
    same = BatchedLidarRoom(2, autoreset_mode=SAME)
    same.reset(seed=0)
    with pytest.raises(ValueError, match="needs_reset"):
        same.set_state({"needs_reset": torch.tensor([True, False])})
    env.set_state({"needs_reset": torch.tensor([True, False])})  # fine in NEXT_STEP


# ---------------------------------------------------------- seeding and state


def _rollout(env, seed, steps=40):
    obs, _ = env.reset(seed=seed)
    gen = torch.Generator().manual_seed(123)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, _, _ = env.step(torch.rand(env.num_envs, 50, generator=gen) < 0.5)
        out += [obs, reward[:, None], terminated[:, None].float()]
    return torch.cat(out, dim=1)


def test_same_seed_same_trajectories():
    env = BatchedLidarRoom(8, noise_mode="actuator")
    first = _rollout(env, seed=10)
    torch.testing.assert_close(first, _rollout(env, seed=10), atol=0, rtol=0)
    torch.testing.assert_close(
        first, _rollout(BatchedLidarRoom(8, noise_mode="actuator"), seed=10), atol=0, rtol=0
    )
    assert not torch.equal(first, _rollout(env, seed=11))
    # rooms are independent draws, not copies
    assert not torch.equal(first[0], first[1])


@pytest.mark.parametrize("mode", [SAME, NEXT])
def test_get_set_state_resumes_exactly(mode):
    n = 16
    env = BatchedLidarRoom(n, noise=0.1, autoreset_mode=mode, max_episode_steps=13)
    env.reset(seed=4)
    for _ in range(5):
        env.step(torch.zeros(n, 50))
    half = torch.arange(n) < n // 2
    positions = env.positions
    positions[half] = torch.tensor([6.02, 5.0])
    env.set_state({"positions": positions})
    a = torch.zeros(n, 50)
    a[half, 25] = 1  # half the rooms end now: NEXT_STEP has restarts pending at the checkpoint
    env.step(a)
    state = env.get_state()
    assert set(state) == {"positions", "rng_state", "episode_steps", "needs_reset"}
    assert state["needs_reset"].tolist() == (half.tolist() if mode is NEXT else [False] * n)
    assert state["episode_steps"][~half].tolist() == [6] * (n // 2)
    gen = torch.Generator().manual_seed(5)
    actions = [torch.rand(n, 50, generator=gen) < 0.5 for _ in range(30)]
    first = [env.step(x) for x in actions]
    other = BatchedLidarRoom(n, noise=0.1, autoreset_mode=mode, max_episode_steps=13)
    other.set_state(state)
    second = [other.step(x) for x in actions]
    for r1, r2 in zip(first, second, strict=True):
        for t1, t2 in zip(r1[:4], r2[:4], strict=True):
            torch.testing.assert_close(t1, t2, atol=0, rtol=0)
    assert any(r[3].any() for r in first)  # truncation timing depends on the restored counters
    for key, value in env.get_state().items():
        torch.testing.assert_close(value, other.get_state()[key], atol=0, rtol=0)
    # get_state is a snapshot
    assert not torch.equal(state["positions"], env.positions)


def test_returned_tensors_are_fresh():
    env = BatchedLidarRoom(3, noise=0.0)
    obs, _ = env.reset(seed=0)
    obs.fill_(-1.0)
    obs2, reward, *_ = env.step(torch.zeros(3, 50))
    assert (obs2 >= 0).all()
    obs2.fill_(-1.0)
    reward.fill_(5.0)
    assert (env.positions >= 0).all()
    obs3, reward3, *_ = env.step(torch.zeros(3, 50))
    assert (obs3 >= 0).all() and (reward3 < 1).all()


def test_positions_are_float32_on_device_and_in_the_room():
    env = BatchedLidarRoom(256)
    env.reset(seed=0)
    for _ in range(50):
        env.step(torch.ones(256, 50) * (torch.rand(256, 1) < 0.5))
    pos = env.positions
    assert pos.dtype == torch.float32 and pos.shape == (256, 2)
    assert pos.min() >= 0 and pos.max() <= 10


def test_requires_grad_actions_are_accepted():
    env = BatchedLidarRoom(2)
    env.reset(seed=0)
    probs = torch.full((2, 50), 0.5, requires_grad=True)
    actions = (probs > 0.4).float() + 0 * probs  # a float tensor still attached to a graph
    obs, reward, *_ = env.step(actions)
    assert not obs.requires_grad and not reward.requires_grad


# ----------------------------------------------------------------------- CUDA


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    cpu, gpu = BatchedLidarRoom(300, noise=0.0), BatchedLidarRoom(300, noise=0.0, device="cuda")
    pos, actions = sample_cases(300, seed=9)
    pos = torch.from_numpy(pos.astype(np.float32))
    actions = torch.from_numpy(actions)
    for x, y in zip(cpu.transition(pos, actions), gpu.transition(pos, actions), strict=True):
        assert y.device.type == "cuda"
        torch.testing.assert_close(x, y.cpu(), atol=TOL, rtol=0)
    gpu.reset(seed=0)
    obs, reward, terminated, truncated, _ = gpu.step(actions.cuda())
    assert obs.device.type == reward.device.type == terminated.device.type == "cuda"
    state = gpu.get_state()
    first = gpu.step(actions.cuda())[0]
    gpu.set_state(state)
    torch.testing.assert_close(gpu.step(actions.cuda())[0], first, atol=0, rtol=0)
