"""The generic network: its wiring for Box actions and discrete observations, a Pendulum
smoke run and a FrozenLake learning run."""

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


def returns_on(env_id: str, policy, trials: int, episodes: int, learn: bool, **make):
    """Episode returns ``[trials, episodes]`` of ``policy`` (a network, or a function);
    ``make``: keyword arguments of :func:`make_vector_env`."""
    env = make_vector_env(env_id, trials, **make)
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


def test_half_bounded_and_scalar_box_actions_keep_every_finite_bound():
    # (one infinite side once dropped every bound: actions reached 2.25 against a high of 1)
    space = spaces.Box(np.float32([-np.inf, 0.0]), np.float32([1.0, 2.0]), dtype=np.float32)
    net = GenericNetwork(n_features=0).setup(PENDULUM_OBS, space, batch_size=500, seed=0)
    actor = net.nodes["agent"]
    assert actor.action_low.tolist() == [-np.inf, 0.0] and actor.action_high.tolist() == [1, 2]
    # sigma "auto": a quarter of the mean range of the entries bounded on both sides (2)
    torch.testing.assert_close(actor.log_sigma.exp(), torch.full((500, 2), 0.5))
    with torch.no_grad():
        actor.weight[:, 0, -1] = 0.8  # a mean near the high of 1: half the draws above it
    action = net.act(torch.zeros(500, 3))
    assert float(action[:, 0].max()) == 1.0 and float(action[:, 0].min()) < -0.5
    assert bool(((action[:, 1] >= 0.0) & (action[:, 1] <= 2.0)).all())
    # a scalar Box: one unit, its bounds
    scalar = spaces.Box(-1.0, 1.0, (), np.float32)
    net = GenericNetwork(n_features=0).setup(PENDULUM_OBS, scalar, batch_size=4, seed=0)
    assert net.nodes["agent"].unit_shape == (1,)
    assert bool((net.act(torch.zeros(4, 3)).abs() <= 1.0).all())


def test_discrete_observations_get_their_one_hot_code_as_the_basis():
    from coagents.nodes import OneHot

    net = GenericNetwork(n_features=3).setup(spaces.Discrete(5), spaces.Discrete(2), batch_size=2)
    assert isinstance(net.nodes["basis"], OneHot) and net.specs["basis"].features == 5
    assert net.specs["state"].features == 5 + 3
    obs = torch.tensor([[3], [0]])
    expected = torch.tensor([[0.0, 0, 0, 1, 0], [1, 0, 0, 0, 0]])
    assert torch.equal(net.nodes["basis"].act(obs), expected)
    assert net.act(obs).shape == (2, 1)
    with pytest.raises(ValueError, match="obs_low/obs_high scale Box observations"):
        GenericNetwork(obs_low=[0.0]).setup(spaces.Discrete(5), spaces.Discrete(2))


def test_the_generic_network_learns_frozen_lake():
    """4 trials x 200 episodes of FrozenLake-v1 4x4, not slippery (a goal 6 steps away,
    reward 1 there, 0 elsewhere; episodes end in a hole or after 100 steps).

    Measured: the fraction of episodes that reach the goal is 0.24 over episodes
    1-50, then 0.43, 0.78 and 0.91 over 151-200 (seed 0, the test's; its trials 1.0,
    0.96, 0.74, 0.94); on fresh seeds 1 and 2, 0.86 and 0.92 over 151-200. A uniformly
    random policy reaches the goal in 0.009 of 800 episodes. The threshold 0.6 is 0.31
    below what seed 0 reached (0.26 below the lowest seed) and far above random.
    """
    net = shipped_generic().setup(spaces.Discrete(16), spaces.Discrete(4), batch_size=4, seed=0)
    make = dict(kwargs={"is_slippery": False}, max_episode_steps=100)
    returns = returns_on("FrozenLake-v1", net, 4, 200, learn=True, **make)
    assert returns[:, 150:].mean() > 0.6


@pytest.mark.parametrize(
    "space",
    [spaces.Dict({"a": spaces.Discrete(2)}), spaces.Tuple((spaces.Discrete(2), spaces.Box(0, 1)))],
    ids=["Dict", "Tuple"],
)
def test_a_composite_observation_space_is_refused_with_the_wrapper_that_flattens_it(space):
    with pytest.raises(TypeError) as refused:
        GenericNetwork().setup(space, spaces.Discrete(2), batch_size=1)
    assert str(refused.value).startswith(
        "GenericNetwork needs a Box, Discrete or MultiBinary observation space, got "
    )
    assert "wrap the env in gymnasium.wrappers.FlattenObservation" in str(refused.value)
