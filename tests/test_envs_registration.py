"""The Gymnasium registrations: ids, entry points, no time limit, module-prefixed make."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import envs
from envs import BatchedLidarRoom, LidarRoomEnv

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("env_id", "modified"), [("LidarRoom-v0", False), ("LidarRoomModified-v0", True)]
)
def test_registered_specs(env_id, modified):
    spec = gym.spec(env_id)
    assert spec.entry_point == "envs.lidar_room:LidarRoomEnv"
    assert spec.vector_entry_point == "envs.batched_room:BatchedLidarRoom"
    assert spec.max_episode_steps is None
    assert spec.kwargs == {"modified": modified}
    env = gym.make(env_id)
    assert isinstance(env.unwrapped, LidarRoomEnv)
    assert env.unwrapped.config.modified is modified
    # no TimeLimit wrapper by default, one if asked for
    assert "TimeLimit" not in str(env)
    assert "TimeLimit" in str(gym.make(env_id, max_episode_steps=5))
    # make passes parameters through
    assert gym.make(env_id, noise=0.0).unwrapped.config.noise == 0.0
    vec = gym.make_vec(
        env_id, num_envs=3, vectorization_mode="vector_entry_point", max_episode_steps=7
    )
    assert isinstance(vec, BatchedLidarRoom) and vec.max_episode_steps == 7


def test_module_prefixed_make_in_a_fresh_interpreter():
    # "envs:LidarRoom-v0" imports the package itself: no prior `import envs`.
    code = (
        "import gymnasium as gym\n"
        "env = gym.make('envs:LidarRoomModified-v0')\n"
        "obs, _ = env.reset(seed=0)\n"
        "assert obs.shape == (20,) and env.unwrapped.config.modified\n"
        "vec = gym.make_vec('envs:LidarRoom-v0', num_envs=2,\n"
        "                   vectorization_mode='vector_entry_point')\n"
        "assert type(vec).__name__ == 'BatchedLidarRoom'\n"
        "print('ok')\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    result = subprocess.run(
        [sys.executable, "-W", "error", "-c", code],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def test_importing_twice_does_not_reregister():
    import importlib
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(envs)
    assert gym.spec("LidarRoom-v0").entry_point == "envs.lidar_room:LidarRoomEnv"
