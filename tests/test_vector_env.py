"""TorchVectorEnv.step: Gymnasium's five values as tensors, with the final observations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from coagents.vector_env import TorchVectorEnv, make_vector_env


def test_sync_env_gives_final_observations_as_one_tensor():
    B, limit = 3, 4
    env = make_vector_env("CartPole-v1", B, max_episode_steps=limit)
    singles = [gym.make("CartPole-v1", max_episode_steps=limit) for _ in range(B)]
    obs = env.reset(seed=5)
    expected = [single.reset(seed=5 + i)[0] for i, single in enumerate(singles)]  # (Sync seeds)
    torch.testing.assert_close(obs, torch.tensor(np.stack(expected)))
    actions = torch.tensor([0, 1, 0])
    for step in range(limit):
        obs, reward, terminated, truncated, info = env.step(actions)
        assert obs.dtype == torch.float32 and reward.shape == (B,)
        assert terminated.dtype == torch.bool and truncated.dtype == torch.bool
        last = [single.step(int(a)) for single, a in zip(singles, actions, strict=True)]
        if step < limit - 1:
            assert "final_obs" not in info and not truncated.any()
    # every copy was cut by the time limit at the same step
    assert truncated.all() and not terminated.any()
    final = info["final_obs"]
    assert isinstance(final, torch.Tensor) and final.dtype == torch.float32
    assert final.shape == (B, 4)
    torch.testing.assert_close(final, torch.tensor(np.stack([r[0] for r in last])))
    assert info["_final_obs"].tolist() == [True] * B
    assert not torch.equal(final, obs)  # obs already starts the next episodes
    env.close()


def test_rows_that_did_not_end_equal_obs():
    env = make_vector_env("CartPole-v1", 2)
    env.reset(seed=0)
    # push copy 0 over (always left) while copy 1 balances a while
    for _ in range(200):
        obs, _, terminated, truncated, info = env.step(torch.tensor([0, _ % 2]))
        if "final_obs" in info and info["_final_obs"].tolist() == [True, False]:
            torch.testing.assert_close(info["final_obs"][1], obs[1])
            assert not torch.equal(info["final_obs"][0], obs[0])
            break
    else:
        raise AssertionError("copy 0 never ended alone")
    env.close()


def test_batched_torch_env_gives_final_observations():
    env = make_vector_env("LidarRoom-v0", 2, max_episode_steps=3)
    env.reset(seed=0)
    action = torch.zeros(2, 50, dtype=torch.long)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(action)
    assert truncated.all()
    final = info["final_obs"]
    assert isinstance(final, torch.Tensor) and final.shape == (2, 20)
    assert info["_final_obs"].dtype == torch.bool and info["_final_obs"].all()
    assert not torch.equal(final, obs)  # the rooms restarted at random positions
    env.close()


class _OtherDtypes:
    """A batched torch env (not a SyncVectorEnv) whose tensors are in other dtypes."""

    num_envs = 2
    single_observation_space = spaces.Box(-1.0, 1.0, (3,))
    single_action_space = spaces.Discrete(2)

    def __init__(self, dtype=torch.float64):
        self.dtype = dtype

    def reset(self, seed=None, options=None):
        return torch.arange(6, dtype=self.dtype).view(2, 3) / 8, {}

    def step(self, action):
        obs = torch.arange(6, dtype=self.dtype).view(2, 3) / 8
        info = {"final_obs": obs * 2, "_final_obs": torch.tensor([1, 0], dtype=torch.uint8)}
        flags = torch.tensor([1, 0], dtype=torch.uint8), torch.tensor([0, 1])
        return obs, torch.tensor([1, 2]), *flags, info


def test_a_batched_env_s_tensors_come_in_the_documented_dtypes():
    env = TorchVectorEnv(_OtherDtypes(), torch.device("cpu"))
    assert env.reset().dtype == torch.float32
    obs, reward, terminated, truncated, info = env.step(torch.tensor([0, 1]))
    assert obs.dtype == reward.dtype == info["final_obs"].dtype == torch.float32
    assert terminated.dtype == truncated.dtype == info["_final_obs"].dtype == torch.bool
    assert reward.tolist() == [1.0, 2.0]
    assert terminated.tolist() == [True, False] and truncated.tolist() == [False, True]
    assert info["_final_obs"].tolist() == [True, False]
    assert torch.equal(obs, torch.arange(6.0).view(2, 3) / 8)


def test_a_batched_env_s_tensors_are_moved_to_the_wrapper_s_device():
    # the meta device stands in for an accelerator (its tensors have no data)
    device = torch.device("cuda" if torch.cuda.is_available() else "meta")
    env = TorchVectorEnv(_OtherDtypes(torch.float32), device)
    assert env.reset().device == device
    obs, reward, terminated, truncated, info = env.step(torch.tensor([0, 1], device=device))
    for tensor in (obs, reward, terminated, truncated, info["final_obs"], info["_final_obs"]):
        assert tensor.device == device


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_batched_env_s_cuda_tensors_are_moved_to_a_cpu_wrapper():
    # (unverified: the machine of the mutation run had no GPU)
    class OnCuda(_OtherDtypes):
        def reset(self, seed=None, options=None):
            obs, info = super().reset(seed, options)
            return obs.cuda(), info

    env = TorchVectorEnv(OnCuda(torch.float32), torch.device("cpu"))
    assert env.reset().device.type == "cpu"
