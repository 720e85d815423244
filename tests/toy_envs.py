"""Tiny batched problems with known solutions, for the learning tests.

Each steps ``B`` independent copies at once and resets finished copies in the
same step (the returned observation then starts the next episode).
"""

from __future__ import annotations

import torch
from gymnasium import spaces


class TwoArmedBandit:
    """One-step episodes; arm ``k`` pays ``N(means[k], 1)``. Observation: the constant 1."""

    observation_space = spaces.Box(0.0, 1.0, (1,))
    action_space = spaces.Discrete(2)

    def __init__(self, batch: int, means=(0.0, 1.0), seed: int = 0):
        self.batch, self.means = batch, torch.tensor(means)
        self.g = torch.Generator().manual_seed(seed)

    def reset(self):
        return torch.ones(self.batch, 1)

    def step(self, action):
        arm = action.reshape(-1)
        reward = self.means[arm] + torch.randn(self.batch, generator=self.g)
        return torch.ones(self.batch, 1), reward, torch.ones(self.batch, dtype=torch.bool)


class Chain:
    """States ``0..n-1``, start 0; action 1 moves right, 0 left (floor at 0).

    Reaching ``n - 1`` pays 1 and ends the episode. Observation: one-hot state.
    """

    action_space = spaces.Discrete(2)

    def __init__(self, batch: int, n: int = 6):
        self.batch, self.n = batch, n
        self.observation_space = spaces.Box(0.0, 1.0, (n,))
        self.state = torch.zeros(batch, dtype=torch.long)

    def obs(self):
        return torch.nn.functional.one_hot(self.state, self.n).float()

    def reset(self):
        self.state.zero_()
        return self.obs()

    def step(self, action):
        move = action.reshape(-1) * 2 - 1
        self.state = (self.state + move).clamp(min=0)
        done = self.state == self.n - 1
        reward = done.float()
        self.state = torch.where(done, 0, self.state)
        return self.obs(), reward, done


class ShortCorridor:
    """Sutton & Barto (2018), Example 13.1: three states look alike; in the
    second, the actions are reversed. Reward -1 per step; the goal is state 3.

    For "right with probability p", ``J(p) = (2p - 4) / (p (1 - p))``, maximal
    at ``p* = 2 - sqrt(2) ~ 0.586``.
    """

    observation_space = spaces.Box(0.0, 1.0, (1,))
    action_space = spaces.Discrete(2)

    def __init__(self, batch: int):
        self.batch = batch
        self.state = torch.zeros(batch, dtype=torch.long)

    def reset(self):
        self.state.zero_()
        return torch.ones(self.batch, 1)

    def step(self, action):
        right = action.reshape(-1) == 1
        right = torch.where(self.state == 1, ~right, right)
        self.state = (self.state + torch.where(right, 1, -1)).clamp(min=0)
        done = self.state == 3
        self.state = torch.where(done, 0, self.state)
        return torch.ones(self.batch, 1), -torch.ones(self.batch), done


def run(learner, env, steps: int):
    """Drive ``learner`` on ``env`` for ``steps`` steps (the trainer's loop, minus logging)."""
    action = learner.act(env.reset())
    for _ in range(steps):
        obs, reward, done = env.step(action)
        action = learner.act(obs)
        learner.learn(reward, done, None)
    return learner
