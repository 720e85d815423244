"""TorchVectorEnv.step: Gymnasium's five values as tensors, with the final observations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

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
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "torch_tensors": True}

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


# -- vector envs built elsewhere, and discrete spaces ---------------------------------------


def _sync(env_id, n, mode, **kwargs):
    return gym.make_vec(
        env_id, n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )


class _NoMetadata:
    """A vector env that says nothing of its autoreset (Gymnasium then assumes NEXT_STEP)."""

    num_envs = 1
    single_observation_space = spaces.Box(-1.0, 1.0, (1,))
    single_action_space = spaces.Discrete(2)


@pytest.mark.parametrize(
    "make",
    [
        lambda: _sync("CartPole-v1", 2, AutoresetMode.NEXT_STEP),  # Gymnasium's default
        lambda: _sync("CartPole-v1", 2, AutoresetMode.DISABLED),
        lambda: gym.make_vec("CartPole-v1", 2, vectorization_mode="vector_entry_point"),
        _NoMetadata,
    ],
    ids=["sync-next-step", "sync-disabled", "cartpole-vector-entry-point", "no-metadata"],
)
def test_a_vector_env_without_same_step_autoreset_is_refused_with_the_fix(make):
    # NEXT_STEP would hand the learner each reset step as a real transition (reward 0,
    # from the terminal or final state into the next episode) and no final_obs at all
    env = make()
    with pytest.raises(ValueError, match=r"SAME_STEP.*vector_kwargs=\{'autoreset_mode'"):
        TorchVectorEnv(env, torch.device("cpu"))
    if hasattr(env, "close"):
        env.close()


def test_an_async_env_steps_as_the_sync_env_final_observations_included():
    # (an AsyncVectorEnv is a numpy env: it was once taken for a torch env and failed at
    # the first episode's end, on its object array of final observations)
    B, limit = 3, 5
    envs = [
        TorchVectorEnv(
            gym.make_vec(
                "CartPole-v1", B, vectorization_mode=mode, max_episode_steps=limit,
                vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
            ),
            torch.device("cpu"),
        )
        for mode in ("sync", "async")
    ]  # fmt: skip
    try:
        assert not envs[1].batched
        first = [env.reset(seed=2) for env in envs]
        assert torch.equal(first[0], first[1])
        ends = 0
        for t in range(12):
            action = torch.tensor([t % 2, (t + 1) % 2, 1])
            sync, asyn = (env.step(action) for env in envs)
            for a, b in zip(sync[:4], asyn[:4], strict=True):
                assert torch.equal(a, b)
            assert ("final_obs" in sync[4]) == ("final_obs" in asyn[4])
            if "final_obs" in sync[4]:
                ends += 1
                assert torch.equal(sync[4]["final_obs"], asyn[4]["final_obs"])
                assert torch.equal(sync[4]["_final_obs"], asyn[4]["_final_obs"])
        assert ends >= 2  # (the time limit cut in: final observations were compared)
    finally:
        for env in envs:
            env.close()


class _NumpyEnv:
    """A SAME_STEP vector env that takes numpy actions only (as Gymnasium's do)."""

    num_envs = 2
    single_observation_space = spaces.Box(-1.0, 1.0, (1,))
    single_action_space = spaces.Discrete(3)
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def reset(self, seed=None, options=None):
        return np.zeros((2, 1), np.float32), {}

    def step(self, action):
        assert isinstance(action, np.ndarray), type(action)
        self.action = action
        return np.zeros((2, 1)), np.ones(2), np.zeros(2, bool), np.zeros(2, bool), {}


def test_an_env_that_does_not_say_it_takes_tensors_is_given_numpy_actions():
    raw = _NumpyEnv()
    env = TorchVectorEnv(raw, torch.device("cpu"))
    assert not env.batched
    obs, reward, *_ = env.step(torch.tensor([2, 0]))
    assert raw.action.tolist() == [2, 0]
    assert obs.dtype == reward.dtype == torch.float32


class _Shifted(gym.Env):
    """Discrete observations and actions that start elsewhere than 0.

    Observation: the step count in the episode, from -1 (``Discrete(4, start=-1)``),
    the episode truncated at its third step; action ``Discrete(2, start=5)``, recorded.
    """

    observation_space = spaces.Discrete(4, start=-1)
    action_space = spaces.Discrete(2, start=5)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.actions = -1, []
        return self.t, {}

    def step(self, action):
        assert self.action_space.contains(action), action
        self.actions.append(int(action))
        self.t += 1
        return self.t, 0.0, False, self.t == 1, {}


def test_discrete_spaces_that_start_elsewhere_are_shifted_both_ways():
    env = TorchVectorEnv(_sync("coagents-test/Shifted-v0", 2, AutoresetMode.SAME_STEP),
                         torch.device("cpu"))  # fmt: skip
    try:
        obs = env.reset(seed=0)
        assert obs.dtype == torch.long and obs.tolist() == [0, 0]  # (env value -1: index 0)
        obs, *_ = env.step(torch.tensor([[0], [1]]))
        assert obs.tolist() == [1, 1]
        assert [e.unwrapped.actions for e in env.env.envs] == [[5], [6]]  # (index + start)
        obs, _, _, truncated, info = env.step(torch.tensor([[1], [1]]))
        assert truncated.tolist() == [True, True]
        assert info["final_obs"].dtype == torch.long and info["final_obs"].tolist() == [2, 2]
        assert obs.tolist() == [0, 0]  # the next episodes' first observations
    finally:
        env.close()


gym.register("coagents-test/Shifted-v0", entry_point=_Shifted)


class _Binary(gym.Env):
    observation_space = spaces.MultiBinary(3)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.array([1, 0, 1], np.int8), {}

    def step(self, action):
        return np.array([0, 1, int(action)], np.int8), 1.0, False, False, {}


def test_multibinary_observations_are_int64_as_their_spec_says():
    env = TorchVectorEnv(_sync("coagents-test/Binary-v0", 2, AutoresetMode.SAME_STEP),
                         torch.device("cpu"))  # fmt: skip
    try:
        assert env.reset().dtype == torch.long
        obs, *_ = env.step(torch.tensor([0, 1]))
        assert obs.dtype == torch.long and obs.tolist() == [[0, 1, 0], [0, 1, 1]]
    finally:
        env.close()


gym.register("coagents-test/Binary-v0", entry_point=_Binary)


@pytest.mark.parametrize("kernel", ["auto", "eager"])
def test_a_discrete_observation_selects_a_multiplexer_source_through_a_time_limit(kernel):
    # (float32 observations of a discrete space once failed the eager multiplexer at once,
    # and the fused one at the first truncation, in the final pass's eager code)
    from coagents import BernoulliActor, CoagentNetwork, Multiplexer, TDCritic, Wire

    env = TorchVectorEnv(_sync("coagents-test/Cycle-v0", 2, AutoresetMode.SAME_STEP),
                         torch.device("cpu"))  # fmt: skip
    net = CoagentNetwork(
        {
            "critic": Wire(TDCritic(kernel=kernel), ["obs"]),
            "prims": Wire(
                BernoulliActor((3, 2), state_independent=True, kernel=kernel), ["obs"],
                critic="critic",
            ),
            "action": Wire(Multiplexer(), ["obs", "prims"]),
        },
        output="action",
    )  # fmt: skip
    net.setup(env.single_observation_space, env.single_action_space, batch_size=2, seed=0)
    try:
        obs = env.reset(seed=0)
        action, cuts = net.act(obs), 0
        for _ in range(7):
            obs, reward, terminated, truncated, info = env.step(action)
            cut = bool(truncated.any())
            cuts += cut
            action = net.act(obs, final_obs=info["final_obs"] if cut else None)
            # the multiplexer passes on the primitive the observation selects
            prims = net.nodes["prims"].a_cur.view(2, 3, 2)
            assert torch.equal(action, prims[torch.arange(2), obs.flatten()])
            net.learn(reward, terminated, truncated if cut else None)
        assert cuts == 2
    finally:
        env.close()


class _Cycle(gym.Env):
    """States 0, 1, 2, 0, ...; reward: the number of ones in the action; truncated at 0."""

    observation_space = spaces.Discrete(3)
    action_space = spaces.MultiBinary(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return 0, {}

    def step(self, action):
        self.s = (self.s + 1) % 3
        return self.s, float(action.sum()), False, self.s == 0, {}


gym.register("coagents-test/Cycle-v0", entry_point=_Cycle)


class _Box64(gym.Env):
    """A float64 Box action space that checks its actions."""

    observation_space = spaces.Box(-1.0, 1.0, (1,))
    action_space = spaces.Box(-0.1, 0.1, (2,), dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        assert self.action_space.contains(action), action
        self.action = action
        return np.zeros(1, np.float32), 0.0, False, False, {}


gym.register("coagents-test/Box64-v0", entry_point=_Box64)


def test_a_float32_action_at_a_bound_reaches_a_float64_space_inside_it():
    # (float32 -0.1 is -0.10000000149: cast to float64 it lay below the space's -0.1, and
    # an actor clipped to its bounds gives exactly such actions)
    env = TorchVectorEnv(_sync("coagents-test/Box64-v0", 2, AutoresetMode.SAME_STEP), "cpu")
    try:
        env.reset(seed=0)
        env.step(torch.tensor([[-0.1, 0.1], [0.05, -0.1]]))
        sent = np.stack([e.unwrapped.action for e in env.env.envs])
        assert sent.dtype == np.float64
        assert sent.tolist() == [[-0.1, 0.1], [np.float32(0.05), -0.1]]
    finally:
        env.close()


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, "SameStep", "SAME_STEP"])
def test_same_step_autoreset_is_recognised_as_the_enum_its_value_or_its_name(mode):
    raw = _NumpyEnv()
    raw.metadata = {"autoreset_mode": mode}
    assert TorchVectorEnv(raw, torch.device("cpu")).num_envs == 2


class _TuplePosition(gym.Env):
    """A walk whose position is kept as a tuple (not an array)."""

    observation_space = spaces.Box(-10.0, 10.0, (1,))
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = (0.0,)
        return np.float32([0.0]), {}

    def step(self, action):
        x = self.state[0] + (1.0 if action else -1.0) * self.np_random.uniform()
        self.state = (x,)
        return np.float32([x]), 0.0, False, False, {}


gym.register("coagents-test/TuplePosition-v0", entry_point=_TuplePosition)


def test_a_position_kept_as_a_tuple_is_saved_and_restored():
    # (the plain attributes once left it out: a resume restored the generator, not the position)
    def make():
        vec = _sync("coagents-test/TuplePosition-v0", 2, AutoresetMode.SAME_STEP)
        return TorchVectorEnv(vec, torch.device("cpu"))

    env, twin = make(), make()
    try:
        env.reset(seed=0)
        for _ in range(5):
            env.step(torch.tensor([1, 0]))
        twin.set_state(env.get_state())
        assert [e.unwrapped.state for e in twin.env.envs] == [
            e.unwrapped.state for e in env.env.envs
        ]
        assert isinstance(twin.env.envs[0].unwrapped.state, tuple)
        for _ in range(5):
            action = torch.tensor([0, 1])
            assert torch.equal(env.step(action)[0], twin.step(action)[0])
    finally:
        env.close()
        twin.close()


def test_a_restored_env_keeps_its_time_limit_s_count():
    """CartPole with a 5-step limit, 3 steps in: a copy given that state is cut after 2 more
    steps, as the original is (the limit's count travels in get_state), not after 5."""
    env, twin = (make_vector_env("CartPole-v1", 2, max_episode_steps=5) for _ in range(2))
    try:
        env.reset(seed=1)
        twin.reset(seed=2)
        action = torch.tensor([0, 1])
        for _ in range(3):
            env.step(action)
        twin.set_state(env.get_state())
        for _ in range(2):
            *a, info_a = env.step(action)
            *b, info_b = twin.step(action)
            for x, y in zip(a, b, strict=True):
                assert torch.equal(x, y)
        truncated = a[3]
        assert truncated.tolist() == [True, True] and not a[2].any()
        assert torch.equal(info_a["final_obs"], info_b["final_obs"])
    finally:
        env.close()
        twin.close()
