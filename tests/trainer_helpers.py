"""Small, fully known pieces for the trainer's tests: a counter env, fake learners, a hook."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from coagents.trainer import Trainer, TrainerSettings
from coagents.vector_env import TorchVectorEnv


class CounterEnv:
    """``B`` copies counting steps; copy ``b``'s episodes terminate after ``lengths[b]`` steps.

    ``lengths[b] = 0``: never. Observation: the step count in the episode ``[B, 1]``;
    reward 1 per step (``1 + action`` with ``action_reward``); ``info["x"]``: the count
    after the step (float32 ``[B]``). A torch vector env with same-step autoreset and
    exact state.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "torch_tensors": True}

    def __init__(self, lengths, report_x: bool = True, action_reward: bool = False):
        self.num_envs = len(lengths)
        self.lengths = torch.tensor(lengths)
        self.single_observation_space = spaces.Box(0.0, 1e9, (1,), np.float32)
        self.single_action_space = spaces.Discrete(2)
        self.count = torch.zeros(self.num_envs, dtype=torch.long)
        self.report_x, self.action_reward = report_x, action_reward
        self.resets = 0

    @property
    def unwrapped(self):
        return self

    def _obs(self):
        return self.count.float().unsqueeze(1)

    def reset(self, seed=None, options=None):
        mask = None if not options else options.get("reset_mask")
        self.resets += 1
        if mask is None:
            self.count.zero_()
        else:
            self.count[torch.as_tensor(mask)] = 0
        return self._obs(), {}

    def step(self, action):
        self.count += 1
        terminated = (self.lengths > 0) & (self.count >= self.lengths)
        truncated = torch.zeros_like(terminated)
        info = {"x": self.count.float()} if self.report_x else {}
        if terminated.any():
            info["final_obs"] = self._obs()
            self.count[terminated] = 0
        reward = torch.ones(self.num_envs)
        if self.action_reward:
            reward = reward + torch.as_tensor(action).reshape(-1).float()
        return self._obs(), reward, terminated, truncated, info

    def get_state(self):
        return {"count": self.count.clone()}

    def set_state(self, state):
        self.count = state["count"].clone()

    def close(self):
        pass


class CounterHook:
    """Records ``x`` as a sum and a mean, and the episode's start count (always 0)."""

    name = "counter"
    goal = False
    metrics = {
        "x_sum": {"reduce": "sum"},
        "x_mean": {"reduce": "mean", "tag": "x", "label": "x per step"},
        "start": {"reduce": "start"},
    }

    def __init__(self, env: CounterEnv):
        self.env = env

    def episode_start(self, ctx):
        return {"start": ctx.env.unwrapped.count.double() + 100.0}


class XInfo:
    """Wraps a CounterEnv so that info carries ``x_sum`` and ``x_mean`` (both = x)."""

    def __init__(self, env: CounterEnv):
        self.inner = env
        for name in ("num_envs", "single_observation_space", "single_action_space", "metadata"):
            setattr(self, name, getattr(env, name))

    @property
    def unwrapped(self):
        return self.inner

    def reset(self, seed=None, options=None):
        return self.inner.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.inner.step(action)
        info = dict(info)
        if "x" in info:
            info["x_sum"] = info["x_mean"] = info.pop("x")
        return obs, reward, terminated, truncated, info

    def get_state(self):
        return self.inner.get_state()

    def set_state(self, state):
        self.inner.set_state(state)

    def close(self):
        pass


class FakeLearner:
    """A learner that learns nothing: acts 1 (greedy) or a torch-global-RNG draw (training).

    Its one parameter, ``weight`` ``[B, 3]``, can be made to blow up at a given
    ``learn`` call; ``act`` can call a function at a given call (e.g. to request
    a stop). Records every call's mode.
    """

    def __init__(self, batch: int, blow_up_at: int | None = None, value: float = float("inf")):
        self.batch_size = batch
        self.training = True
        self.weight = torch.zeros(batch, 3)
        self.learns = 0
        self.acts = 0
        self.blow_up_at, self.value = blow_up_at, value
        self.on_act: dict[int, object] = {}
        self.eval_acts = 0
        self.resets: list[list[bool]] = []

    def train(self, mode: bool = True):
        self.training = mode
        return self

    def act(self, obs, final_obs=None):
        self.acts += 1
        if self.acts in self.on_act:
            self.on_act[self.acts]()
        if not self.training:
            self.eval_acts += 1
            torch.rand(3)  # a draw from the global generator: evaluation must restore it
            return torch.ones(self.batch_size, dtype=torch.long)
        return (torch.rand(self.batch_size) < 0.5).long()

    def learn(self, reward, terminated, truncated=None, *, mask=None):
        if not self.training:
            raise RuntimeError("learn() in eval mode")
        self.learns += 1
        if self.blow_up_at is not None and self.learns >= self.blow_up_at:
            self.weight[0, 1] = self.value
        return {"agent": torch.full((self.batch_size,), 0.5)}

    def reset(self, mask):
        self.resets.append(torch.as_tensor(mask).tolist())

    def state_dict(self):
        return {"weight": self.weight.clone(), "learns": torch.tensor(self.learns)}

    def load_state_dict(self, state):
        self.weight = state["weight"].clone()
        self.learns = int(state["learns"])


def counter_trainer(
    tmp_path, lengths, settings=None, learner=None, hook=True, action_reward=False, **kwargs
):
    """A Trainer on a CounterEnv (wrapped so info carries the hook's keys)."""
    raw = CounterEnv(lengths, action_reward=action_reward)
    env = TorchVectorEnv(XInfo(raw) if hook else raw, torch.device("cpu"))
    learner = learner or FakeLearner(len(lengths))
    settings = settings or TrainerSettings(episodes=3, progress=False, failure_steps=None)
    task = CounterHook(raw) if hook else None
    trainer = Trainer(learner, env, tmp_path, settings, tensorboard=False, task=task, **kwargs)
    return trainer, raw, learner
