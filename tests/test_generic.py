"""The generic network for Box action spaces: its wiring, and a Pendulum smoke run."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hydra.utils import instantiate
from omegaconf import OmegaConf

from coagents.generic import GenericNetwork
from coagents.units import GaussianActor, TDCritic
from coagents.vector_env import make_vector_env
from tests.helpers import ROOT

PENDULUM_OBS = spaces.Box(np.float32([-1, -1, -8]), np.float32([1, 1, 8]), dtype=np.float32)
PENDULUM_ACT = spaces.Box(-2.0, 2.0, (1,), np.float32)


def test_box_actions_get_a_gaussian_actor_on_a_critic():
    net = GenericNetwork(n_features=8).setup(PENDULUM_OBS, PENDULUM_ACT, batch_size=3)
    actor, critic = net.nodes["agent"], net.nodes["critic"]
    assert isinstance(actor, GaussianActor) and isinstance(critic, TDCritic)
    assert net.graph["agent"].critic == "critic" and net.graph["agent"].inputs == ["state"]
    assert actor.unit_shape == (1,) and actor.in_features == net.specs["state"].features
    # sigma, sigma_min, sigma_max "auto": a quarter, a fortieth and a half of the range 4
    torch.testing.assert_close(actor.log_sigma.exp(), torch.full((3, 1), 1.0))
    assert (actor.sigma_min, actor.sigma_max) == (0.1, 2.0)
    action = net.act(torch.zeros(3, 3))
    assert action.shape == (3, 1) and action.dtype == torch.float32
    assert bool(((action >= -2.0) & (action <= 2.0)).all())
    wide = spaces.Box(np.float32([-1, 0]), np.float32([1, 10]), dtype=np.float32)
    net = GenericNetwork(n_features=0, actor={"sigma": 0.3}).setup(PENDULUM_OBS, wide)
    assert net.nodes["agent"].unit_shape == (2,)
    assert torch.allclose(net.nodes["agent"].log_sigma.exp(), torch.tensor(0.3))
    torch.testing.assert_close(net.nodes["agent"].action_high, torch.tensor([1.0, 10.0]))


def test_apca_groups_follow_the_nodes_built():
    groups = {"k": 2, "groups": [["agent"], ["features"]]}
    net = GenericNetwork(n_features=4, apca=groups).setup(PENDULUM_OBS, PENDULUM_ACT)
    assert net.groups == [["agent"], ["features"]] and net.schedule.k == 2
    # no feature coagents: one group is left, so APCA(2) has nothing to alternate
    with pytest.raises(ValueError, match="apca has one group, \\['agent'\\]"):
        GenericNetwork(n_features=0, apca=groups).setup(PENDULUM_OBS, PENDULUM_ACT)
    assert GenericNetwork(n_features=0, apca={**groups, "k": 0}).setup(
        PENDULUM_OBS, PENDULUM_ACT
    ).groups == [["agent"]]


def shipped_generic(optimistic_value: float = 0.0, k: int = 0) -> GenericNetwork:
    """conf/network/generic.yaml, as train.py instantiates it for an env with bounded obs."""
    cfg = OmegaConf.create(
        {
            "env": {"obs_low": None, "obs_high": None, "optimistic_value": optimistic_value},
            "trainer": {"k": k},
            "network": OmegaConf.load(ROOT / "conf" / "network" / "generic.yaml"),
        }
    )
    return instantiate(cfg.network, _convert_="all")


def test_the_shipped_config_builds_for_box_actions():
    net = shipped_generic(k=3).setup(PENDULUM_OBS, PENDULUM_ACT, batch_size=2)
    actor = net.nodes["agent"]
    assert isinstance(actor, GaussianActor) and actor.normalize_step and actor.learn_sigma
    assert float(actor.alpha[0, 0]) == pytest.approx(0.003)
    assert net.schedule.k == 3 and net.groups == [["agent"], ["features"]]


def returns_on(env_id: str, policy, trials: int, episodes: int, learn: bool):
    """Episode returns ``[trials, episodes]`` of ``policy`` (a network, or a function)."""
    env = make_vector_env(env_id, trials)
    out = [[] for _ in range(trials)]
    total = torch.zeros(trials)
    action = policy(env.reset(seed=0))
    while min(len(r) for r in out) < episodes:
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        if learn:
            action = policy.act(obs, final_obs=info["final_obs"] if truncated.any() else None)
            policy.learn(reward, terminated, truncated)
        else:
            action = policy(obs)
        for i in (terminated | truncated).nonzero().flatten().tolist():
            out[i].append(float(total[i]))
            total[i] = 0.0
    env.close()
    return torch.tensor([r[:episodes] for r in out])


@pytest.mark.slow
def test_the_generic_network_learns_pendulum():
    """A smoke check, not a benchmark: 4 trials x 100 episodes (20,000 steps each).

    Measured (seed 0): mean return -1311 over episodes 1-20, then -1231, -895,
    -789 and -690 over 81-100 (trials: -883, -526, -1068, -283); a uniformly
    random policy: -1195 +- 32 (s.e., 80 episodes). The threshold -1000 is 310
    below what was reached and about 200 (6 s.e.) above random.
    """
    net = shipped_generic().setup(PENDULUM_OBS, PENDULUM_ACT, batch_size=4, seed=0)
    learned = returns_on("Pendulum-v1", net, 4, 100, learn=True)
    g = torch.Generator().manual_seed(0)
    random = returns_on(
        "Pendulum-v1", lambda o: 4 * torch.rand(o.shape[0], 1, generator=g) - 2, 4, 20, False
    )
    assert learned[:, 80:].mean() > -1000
    assert random.mean() < -1100  # (the task is not easy: random is far below)
