"""The C step of the batched rooms against the torch step, its reference: bit-identical.

Both backends are driven with the same seed and actions through whole
episodes (agents steered to the goal, so episodes end by reaching it, and
cut by a step cap), in both autoreset modes, both tasks, both noise modes
and terminal potentials; every returned tensor, every info entry and the
state must be equal exactly (``torch.equal``), and a state saved on one
backend continues identically on the other.
"""

from __future__ import annotations

import itertools
import os
import pickle
import subprocess
import sys
from copy import deepcopy

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from envs import BatchedLidarRoom, native_room
from tests.test_envs_batched import towards

pytestmark = pytest.mark.skipif(native_room.library() is None, reason="no C room step")

SAME, NEXT = AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP


def _pair(n, **kwargs):
    torch_env = BatchedLidarRoom(n, backend="torch", **kwargs)
    c_env = BatchedLidarRoom(n, backend="native", **kwargs)
    assert (torch_env.backend, c_env.backend) == ("torch", "native")
    return torch_env, c_env


def _actions(env, g, step, modified):
    """Mostly steered to the goal (episodes end there), sometimes random; dtypes vary."""
    pos = env.positions.numpy()
    steer = np.stack([towards(p, modified) for p in pos])
    random = torch.rand(env.num_envs, 50, generator=g) < 0.4
    pick = torch.rand(env.num_envs, 1, generator=g) < 0.7
    actions = torch.where(pick, torch.from_numpy(steer), random)
    dtype = (torch.bool, torch.long, torch.float32, torch.uint8, torch.float64)[step % 5]
    return actions.to(dtype)


def _same(a, b, where):
    for x, y in zip(a[:4], b[:4], strict=True):
        assert x.dtype == y.dtype and torch.equal(x, y), where
    assert a[4].keys() == b[4].keys(), where
    for key in a[4]:
        assert torch.equal(a[4][key], b[4][key]), (key, where)


CASES = list(
    itertools.product(
        [False, True],  # modified
        ["global", "actuator"],  # noise mode
        [SAME, NEXT],
        [None, 25],  # step cap
        ["zero", "state"],  # terminal potential
    )
)


@pytest.mark.parametrize("modified, noise_mode, mode, cap, terminal", CASES)
def test_the_c_step_gives_the_torch_steps_floats(modified, noise_mode, mode, cap, terminal):
    kwargs = dict(
        modified=modified, noise_mode=noise_mode, autoreset_mode=mode, max_episode_steps=cap,
        terminal_potential=terminal, gamma=0.99 if terminal == "zero" else 1.0,
    )  # fmt: skip
    envs = _pair(6, **kwargs)
    obs = [env.reset(seed=11)[0] for env in envs]
    assert torch.equal(*obs)
    g = torch.Generator().manual_seed(3)
    ended = 0
    for step in range(150):
        actions = _actions(envs[0], g, step, modified)
        results = [env.step(actions) for env in envs]
        _same(*results, (step, kwargs))
        ended += int(results[0][2].sum())
    assert ended >= 6  # the goal was reached, in several rooms
    states = [env.get_state() for env in envs]
    for key in states[0]:
        assert torch.equal(states[0][key], states[1][key]), key


@pytest.mark.parametrize("mode", [SAME, NEXT])
def test_what_a_step_returns_is_never_overwritten_by_later_steps(mode):
    """Callers may keep every tensor a step hands out (its info entries too):
    later steps, episode ends and restarts leave each one as it was returned."""
    for env in _pair(4, autoreset_mode=mode, max_episode_steps=9):
        env.reset(seed=3)
        g = torch.Generator().manual_seed(2)
        kept = []
        for step in range(40):
            obs, reward, terminated, truncated, info = env.step(_actions(env, g, step, False))
            returned = [obs, reward, terminated, truncated, *info.values()]
            kept.append((returned, [t.clone() for t in returned]))
        assert sum(int((r[2] | r[3]).sum()) for r, _ in kept) >= 8  # episodes ended
        for step, (returned, copies) in enumerate(kept):
            for tensor, copy in zip(returned, copies, strict=True):
                assert torch.equal(tensor, copy), (env.backend, step)


def test_a_state_saved_on_one_backend_continues_on_the_other():
    torch_env, c_env = _pair(4, autoreset_mode=NEXT)
    torch_env.reset(seed=5)
    g = torch.Generator().manual_seed(0)
    for step in range(40):
        torch_env.step(_actions(torch_env, g, step, False))
    c_env.reset(seed=0)
    c_env.set_state(torch_env.get_state())
    for step in range(60):
        actions = _actions(torch_env, g, step, False)
        _same(torch_env.step(actions), c_env.step(actions), step)


def test_reset_masks_and_noise_free_rooms_agree():
    envs = _pair(5, noise=0.0, autoreset_mode=SAME)
    for env in envs:
        env.reset(seed=2)
    g = torch.Generator().manual_seed(1)
    for step in range(30):
        actions = _actions(envs[0], g, step, False)
        _same(envs[0].step(actions), envs[1].step(actions), step)
        if step % 7 == 3:
            mask = torch.rand(5, generator=g) < 0.5
            assert torch.equal(*(env.reset(options={"reset_mask": mask})[0] for env in envs))


@pytest.mark.parametrize("value", [2, -1, 0.5, float("nan")])
def test_bad_action_values_are_refused_as_on_torch(value):
    for env in _pair(3):
        env.reset(seed=0)
        actions = torch.zeros(3, 50)
        actions[1, 7] = value
        with pytest.raises(ValueError, match="must hold only 0 and 1"):
            env.step(actions)


def test_unvalidated_actions_are_used_as_floats_on_both():
    envs = _pair(2, validate=False, noise=0.0)
    for env in envs:
        env.reset(seed=0)
    actions = torch.zeros(2, 50, dtype=torch.int32)
    actions[:, 3] = 2  # twice the velocity, unchecked
    _same(envs[0].step(actions), envs[1].step(actions), "int32")


def test_backend_argument_is_checked():
    with pytest.raises(ValueError, match="backend must be one of"):
        BatchedLidarRoom(1, backend="fast")


def test_turned_off_by_the_environment_variable():
    code = "from envs import BatchedLidarRoom; print(BatchedLidarRoom(2).backend)"
    env = dict(os.environ, COAGENTS_NATIVE="0")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip() == "torch", out.stderr
    code = "from envs import BatchedLidarRoom; BatchedLidarRoom(2, backend='native')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode != 0 and "backend='native' but" in out.stderr


@pytest.mark.parametrize("dtype", [torch.long, torch.float32, torch.bool, torch.int32])
def test_strided_actions_are_read_as_their_values(dtype):
    # [3, 50] actions that are a transposed view: C must not read their raw memory
    # (int64: the network's own dtype, C's fast path; the others converted first)
    envs = _pair(3, noise=0.0, autoreset_mode=SAME)
    for env in envs:
        env.reset(seed=1)
    g = torch.Generator().manual_seed(0)
    for step in range(10):
        actions = (torch.rand(50, 3, generator=g) < 0.5).to(dtype).t()  # [3, 50], strided
        assert not actions.is_contiguous()
        _same(envs[0].step(actions), envs[1].step(actions), step)


@pytest.mark.parametrize("shape", [(3, 49), (3, 51), (2, 50), (3, 50, 1)])
def test_int64_actions_of_another_shape_are_refused_on_both(shape):
    # C reads [N, 50] of them: fewer would be read past the tensor's end
    for env in _pair(3):
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"shape \(3, 50\)"):
            env.step(torch.zeros(shape, dtype=torch.long))


# -- copies (the trainer's evaluation env is a deep copy) ----------------------------------
COPIES = {"deepcopy": deepcopy, "pickle": lambda env: pickle.loads(pickle.dumps(env))}


def _mid_episode(mode, **kwargs):
    """A C-stepped room batch stopped on a step where rooms ended (in NEXT_STEP mode they
    restart on the next step), with the actions' generator."""
    env = BatchedLidarRoom(
        5, backend="native", autoreset_mode=mode, max_episode_steps=25, **kwargs
    )  # fmt: skip
    env.reset(seed=7)
    g = torch.Generator().manual_seed(4)
    for step in range(200):
        _, _, terminated, truncated, _ = env.step(_actions(env, g, step, False))
        if step >= 10 and bool((terminated | truncated).any()):
            return env, g, step + 1
    raise AssertionError("no episode ended")


@pytest.mark.parametrize("how", sorted(COPIES))
@pytest.mark.parametrize("mode", [SAME, NEXT])
@pytest.mark.parametrize("noise_mode", ["global", "actuator"])
def test_a_copy_mid_episode_steps_exactly_as_the_original(how, mode, noise_mode):
    """The copy has its own C state (a room_t at another address, its own tensors) and,
    given the same actions, gives the original's floats, episode ends included."""
    env, g, start = _mid_episode(mode, noise_mode=noise_mode)
    twin = COPIES[how](env)
    assert twin.backend == "native" and twin._native is not env._native
    assert twin._native.address != env._native.address
    for name in ("_pos", "_d2s", "_steps", "_done", "_pending", "_scale", "_obs_like"):
        assert getattr(twin, name).data_ptr() != getattr(env, name).data_ptr(), name
    g_twin = torch.Generator()
    g_twin.set_state(g.get_state())
    ended = 0
    for step in range(start, start + 150):
        a = env.step(_actions(env, g, step, False))
        b = twin.step(_actions(twin, g_twin, step, False))
        _same(a, b, (how, mode, step))
        ended += int((a[2] | a[3]).sum())
    assert ended >= 10  # ends by the goal and by the cap, after the copy
    for key, value in env.get_state().items():
        assert torch.equal(value, twin.get_state()[key]), key


@pytest.mark.parametrize("how", sorted(COPIES))
def test_stepping_a_copy_leaves_the_original_as_it_was(how):
    env, g, start = _mid_episode(NEXT)
    before = env.get_state()
    reference = BatchedLidarRoom(5, backend="torch", autoreset_mode=NEXT, max_episode_steps=25)
    reference.reset(seed=0)
    reference.set_state(before)
    twin = COPIES[how](env)
    g_twin = torch.Generator().manual_seed(99)
    for step in range(60):  # other actions, episode ends and restarts, in the copy only
        twin.step(_actions(twin, g_twin, step, False))
    assert not torch.equal(twin.get_state()["positions"], before["positions"])
    for key, value in env.get_state().items():
        assert torch.equal(value, before[key]), key
    for step in range(start, start + 60):  # and the original goes on as a fresh room would
        actions = _actions(env, g, step, False)
        _same(env.step(actions), reference.step(actions), step)


def test_a_pickled_room_loads_on_the_torch_step_where_c_is_off():
    env, _, _ = _mid_episode(SAME)
    code = (
        "import pickle, sys, torch; env = pickle.load(sys.stdin.buffer); "
        "print(env.backend, env._native is None, env.step(torch.zeros(5, 50))[0].shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        input=pickle.dumps(env),
        capture_output=True,
        env=dict(os.environ, COAGENTS_NATIVE="0"),
    )
    assert out.stdout.decode().split() == ["torch", "True", "torch.Size([5,", "20])"], out.stderr


def test_the_c_handle_alone_refuses_copies_by_name():
    env = BatchedLidarRoom(2, backend="native")
    for how in COPIES.values():
        with pytest.raises(TypeError, match="copy its BatchedLidarRoom instead"):
            how(env._native)
