"""Box actions and their bounds: one rule on every path (:mod:`coagents.spaces`).

A ``Box`` action reaches the env clipped to the space's bounds, whoever made it;
a learner whose declared output bounds are missing or wider than the space's
is warned about (:class:`ActionBoundsWarning`, naming the node, the entry and
both bounds) when it is set up for the space, handed to the trainer, or built
by ``train.py`` (a line in train.log). Bounds inside the space's are silent.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from coagents.checkpoint import read_checkpoint
from coagents.generic import GenericNetwork
from coagents.metrics import read_metrics
from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Concat, Multiplexer
from coagents.spaces import ActionBoundsWarning
from coagents.trainer import Trainer, TrainerSettings
from coagents.units import GaussianActor, QLambda, TDCritic
from coagents.vector_env import TorchVectorEnv, make_vector_env
from tests.helpers import train

PENDULUM_OBS = spaces.Box(np.float32([-1, -1, -8]), np.float32([1, 1, 8]), dtype=np.float32)
PENDULUM_ACT = spaces.Box(-2.0, 2.0, (1,), np.float32)
UNIT_OBS = spaces.Box(0.0, 1.0, (1,), np.float32)


class _Recorder(gym.Env):
    """Episodes of ``length`` steps (by default a scalar ``Box(-1, 1)`` action, shape
    ``()``); each step's reward is ``-sum(a^2)`` of the action
    the env receives (as MountainCarContinuous charges its force), recorded in
    ``received``. Observation: the step count over ``length``."""

    def __init__(self, low=-1.0, high=1.0, dtype="float32", length=4):
        dtype = np.dtype(dtype)
        low, high = np.asarray(low, dtype), np.asarray(high, dtype)
        self.action_space = spaces.Box(low, high, dtype=dtype)
        self.observation_space = UNIT_OBS
        self.length, self.state, self.received = length, 0, []

    def _obs(self):
        return np.array([self.state / self.length], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return self._obs(), {}

    def step(self, action):
        action = np.array(action, copy=True)
        self.received.append(action)
        self.state += 1
        reward = -float(np.sum(action.astype(np.float64) ** 2))
        return self._obs(), reward, self.state >= self.length, False, {}


gym.register("coagents-test/BoxRecorder-v0", entry_point=_Recorder)


def received(env: TorchVectorEnv) -> np.ndarray:
    """Every action each copy received ``[B, steps, *shape]``."""
    return np.stack([np.stack(copy.unwrapped.received) for copy in env.env.envs])


def gaussian_net(n: int = 1, *, critic_alpha: float = 0.0, **actor) -> CoagentNetwork:
    """basis -> critic, and a Gaussian actor on it (no learning unless asked)."""
    actor = {"alpha": 0.0, "alpha_sigma": 0.0, "sigma": 0.01, **actor}
    return CoagentNetwork(
        {
            "basis": Wire(BasisNode(kind="identity"), ["obs"]),
            "critic": Wire(TDCritic(alpha=critic_alpha), ["basis"]),
            "agent": Wire(GaussianActor(n, **actor), ["basis"], critic="critic"),
        },
        output="agent",
    )


def setup_quietly(net, obs_space, act_space, **kwargs):
    """``net.setup``, failing on any ActionBoundsWarning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", ActionBoundsWarning)
        return net.setup(obs_space, act_space, **kwargs)


# -- the rule at the env boundary ------------------------------------------------------------
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_box_actions_reach_a_numpy_env_clipped_entry_by_entry_and_the_learner_s_are_kept(dtype):
    # entry 0 bounded on both sides, entry 1 on neither, entry 2 in [0, 0.5]
    kwargs = dict(low=[-1.0, -np.inf, 0.0], high=[1.0, np.inf, 0.5], dtype=dtype)
    env = make_vector_env("coagents-test/BoxRecorder-v0", 2, kwargs=kwargs)
    try:
        env.reset(seed=0)
        action = torch.tensor([[7.0, -9.0, -3.0], [-0.5, 1e6, 0.25]])
        env.step(action)
        sent = received(env)[:, 0]
        assert sent.dtype == np.dtype(dtype)
        assert sent.tolist() == [[1.0, -9.0, 0.0], [-0.5, 1e6, 0.25]]
        assert action.tolist() == [[7.0, -9.0, -3.0], [-0.5, 1e6, 0.25]]  # (not in place)
    finally:
        env.close()


def test_mountain_car_continuous_charges_the_clipped_force():
    # reward -0.1 a^2 of the action it gets (no goal in one step from x in [-0.6, -0.4]):
    # 3.0 clipped to its high of 1 costs 0.1, not 0.9; -0.5 is inside and costs 0.025
    env = make_vector_env("MountainCarContinuous-v0", 2)
    try:
        env.reset(seed=0)
        _, reward, *_ = env.step(torch.tensor([[3.0], [-0.5]]))
        torch.testing.assert_close(reward, torch.tensor([-0.1, -0.025]))
    finally:
        env.close()


class _TorchBoxEnv:
    """A torch vector env (``torch_tensors``) with a float64 ``Box(-0.1, [0.1, 2.5])``
    action of two entries, recording the tensor it is stepped with."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "torch_tensors": True}
    num_envs = 2
    single_observation_space = UNIT_OBS
    single_action_space = spaces.Box(np.array([-0.1, -1.5]), np.array([0.1, 2.5]), dtype=np.float64)

    def reset(self, seed=None, options=None):
        return torch.zeros(2, 1), {}

    def step(self, action):
        self.action = action
        return torch.zeros(2, 1), torch.zeros(2), torch.zeros(2, dtype=torch.bool), \
            torch.zeros(2, dtype=torch.bool), {}  # fmt: skip


def test_a_torch_env_s_box_actions_are_clamped_inside_the_space_in_their_own_dtype():
    raw = _TorchBoxEnv()
    env = TorchVectorEnv(raw, torch.device("cpu"))
    env.step(torch.tensor([[0.5, 9.0], [-0.1, -9.0]]))  # float32
    assert raw.action.dtype == torch.float32
    # float32's nearest 0.1 is 0.10000000149, above the space's float64 0.1: the next float32
    # below it, 0.099999994, is the largest float32 inside; likewise for -0.1
    inside = float(torch.tensor(0.1).nextafter(torch.tensor(0.0)))
    assert raw.action[:, 0].tolist() == [inside, -inside]
    assert raw.action[:, 1].tolist() == [2.5, -1.5]
    # an integer tensor: to the integers inside [-1.5, 2.5]
    env.step(torch.tensor([[0, 9], [0, -9]]))
    assert raw.action.dtype == torch.long and raw.action[:, 1].tolist() == [2, -1]


# -- the warning at setup --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("bounds", "shown"),
    [
        ({}, "entry 0: declared [-inf, inf], the space's [-2, 2]"),
        ({"low": -5.0, "high": 5.0}, "entry 0: declared [-5, 5], the space's [-2, 2]"),
        ({"low": -2.0, "high": 3.0}, "entry 0: declared [-2, 3], the space's [-2, 2]"),
        ({"low": -2.0}, "entry 0: declared [-2, inf], the space's [-2, 2]"),
    ],
)
def test_an_actor_whose_bounds_are_missing_or_wider_than_the_box_s_is_named_at_setup(bounds, shown):
    with pytest.warns(ActionBoundsWarning) as caught:
        gaussian_net(**bounds).setup(PENDULUM_OBS, PENDULUM_ACT)
    (message,) = [str(w.message) for w in caught]
    assert message.startswith("network output 'agent': its declared bounds")
    assert shown in message and "clipped to the space's bounds before each env.step" in message


def test_only_the_entries_that_exceed_a_partly_infinite_box_are_named():
    space = spaces.Box(np.float32([-1, -np.inf, 0]), np.float32([1, np.inf, np.inf]))
    with pytest.warns(ActionBoundsWarning) as caught:
        gaussian_net(3).setup(UNIT_OBS, space)
    (message,) = [str(w.message) for w in caught]
    assert "entry 0: declared [-inf, inf], the space's [-1, 1]" in message
    assert "entry 2: declared [-inf, inf], the space's [0, inf]" in message
    assert "entry 1" not in message  # (unbounded both ways, as the space)


def test_many_entries_are_listed_up_to_four():
    with pytest.warns(ActionBoundsWarning) as caught:
        gaussian_net(6).setup(UNIT_OBS, spaces.Box(-1.0, 1.0, (2, 3), np.float32))
    (message,) = [str(w.message) for w in caught]
    assert "entry 3:" in message and "entry 4:" not in message
    assert "and 2 more entries" in message


@pytest.mark.parametrize(
    ("bounds", "space"),
    [
        ({"low": -2.0, "high": 2.0}, PENDULUM_ACT),  # the space's own
        ({"low": -1.0, "high": 0.5}, PENDULUM_ACT),  # narrower, by choice
        # float32's 0.7 is 0.69999999: a bound of 0.7 is the space's once cast to float32
        ({"low": -0.7, "high": 0.7}, spaces.Box(-0.7, 0.7, (1,), np.float32)),
        ({"low": -0.7, "high": 0.7}, spaces.Box(-0.7, 0.7, (1,), np.float64)),
        ({"low": [-1.0, -3.0], "high": [1.0, math.inf]}, spaces.Box(
            np.array([-1.0, -np.inf]), np.array([1.0, np.inf]), dtype=np.float64)),
        ({}, spaces.Box(-np.inf, np.inf, (2,), np.float32)),  # an unbounded space
    ],
)  # fmt: skip
def test_bounds_inside_the_box_s_are_silent(bounds, space):
    n = int(np.prod(space.shape))
    net = setup_quietly(gaussian_net(n, **bounds), UNIT_OBS, space, batch_size=2)
    assert net.output.shape == (n,)


def test_the_wrong_size_is_refused_naming_the_output_and_a_bound_of_the_wrong_length_the_node():
    with pytest.raises(ValueError, match=r"network output 'agent': its output is real \(2,\)"):
        gaussian_net(2).setup(PENDULUM_OBS, PENDULUM_ACT)
    with pytest.raises(ValueError, match=r"node 'agent' \(GaussianActor\): low must be a number"):
        gaussian_net(2, low=[-1.0, -1.0, -1.0]).setup(
            PENDULUM_OBS, spaces.Box(-1.0, 1.0, (2,), np.float32)
        )


# -- structural nodes between the actor and the output carry its bounds -----------------------
def test_a_concat_of_a_half_bounded_actor_carries_both_sides():
    # (a GaussianActor with a low alone once gave a spec without a high: Concat failed)
    net = CoagentNetwork(
        {
            "basis": Wire(BasisNode(kind="identity"), ["obs"]),
            "critic": Wire(TDCritic(), ["basis"]),
            "a": Wire(GaussianActor(1, low=0.0), ["basis"], critic="critic"),
            "b": Wire(GaussianActor(1, low=0.0, high=1.0), ["basis"], critic="critic"),
            "out": Wire(Concat(), ["a", "b"]),
        },
        output="out",
    )
    space = spaces.Box(0.0, 1.0, (2,), np.float32)
    with pytest.warns(ActionBoundsWarning) as caught:
        net.setup(UNIT_OBS, space)
    assert net.output.low.tolist() == [0.0, 0.0] and net.output.high.tolist() == [math.inf, 1.0]
    (message,) = [str(w.message) for w in caught]
    assert "network output 'out'" in message and "entry 0: declared [0, inf]" in message
    assert "entry 1" not in message


def _multiplexed(grouped: bool) -> CoagentNetwork:
    """A Q agent selecting one of two bounded actors, [-1, 1] or [0, 2]."""
    nodes = {
        "basis": Wire(BasisNode(kind="identity"), ["obs"]),
        "critic": Wire(TDCritic(), ["basis"]),
        "select": Wire(QLambda(1, 2), ["basis"]),
    }
    if grouped:  # one population of two groups of one unit
        actor = GaussianActor((2, 1), low=[-1.0, 0.0], high=[1.0, 2.0])
        nodes["actors"] = Wire(actor, ["basis"], critic="critic")
        nodes["action"] = Wire(Multiplexer(), ["select", "actors"])
    else:
        nodes["a"] = Wire(GaussianActor(1, low=-1.0, high=1.0), ["basis"], critic="critic")
        nodes["b"] = Wire(GaussianActor(1, low=0.0, high=2.0), ["basis"], critic="critic")
        nodes["action"] = Wire(Multiplexer(), ["select", "a", "b"])
    return CoagentNetwork(nodes, output="action")


@pytest.mark.parametrize("grouped", [False, True])
def test_a_multiplexer_of_bounded_actors_is_bounded_by_their_hull(grouped):
    net = setup_quietly(_multiplexed(grouped), UNIT_OBS, spaces.Box(-1.0, 2.0, (1,), np.float32))
    assert net.output.low.tolist() == [-1.0] and net.output.high.tolist() == [2.0]
    with pytest.warns(ActionBoundsWarning, match=r"entry 0: declared \[-1, 2\], the space's"):
        _multiplexed(grouped).setup(UNIT_OBS, spaces.Box(-1.0, 1.0, (1,), np.float32))


# -- the generic network (conf/network/generic.yaml) -----------------------------------------
@pytest.mark.parametrize(
    "space",
    [
        PENDULUM_ACT,
        spaces.Box(-1.0, 1.0, (1,), np.float32),  # MountainCarContinuous's
        spaces.Box(np.float32([-np.inf, 0.0]), np.float32([1.0, 2.0])),
        spaces.Box(-1.0, 1.0, (2,), np.float64),
    ],
)
def test_the_generic_network_s_actor_takes_the_space_s_bounds_silently(space):
    setup_quietly(GenericNetwork(n_features=0), PENDULUM_OBS, space)


def test_the_generic_network_takes_actor_bounds_that_replace_the_space_s():
    net = setup_quietly(
        GenericNetwork(n_features=0, actor={"low": -1.0, "high": 0.5}), PENDULUM_OBS, PENDULUM_ACT
    )
    actor = net.nodes["agent"]
    assert actor.action_low.tolist() == [-1.0] and actor.action_high.tolist() == [0.5]
    # sigma "auto": a quarter, a fortieth and a half of the actor's range, 1.5
    torch.testing.assert_close(actor.log_sigma.exp(), torch.full((1, 1), 0.375))
    assert (actor.sigma_min, actor.sigma_max) == pytest.approx((0.0375, 0.75))
    with pytest.warns(ActionBoundsWarning, match=r"declared \[-5, 2\], the space's \[-2, 2\]"):
        GenericNetwork(n_features=0, actor={"low": -5.0}).setup(PENDULUM_OBS, PENDULUM_ACT)
    with pytest.raises(ValueError, match=r"GenericNetwork: actor.low must be a number or a list "
                       r"of 1 \(one per entry of the action space Box"):  # fmt: skip
        GenericNetwork(n_features=0, actor={"low": [-1.0, -1.0]}).setup(PENDULUM_OBS, PENDULUM_ACT)
    with pytest.raises(ValueError, match="actor.high must be a number or a list of 1"):
        GenericNetwork(n_features=0, actor={"high": "big"}).setup(PENDULUM_OBS, PENDULUM_ACT)


# -- the trainer: training, greedy evaluation, checkpoints, resume ----------------------------
def far_mean(net: CoagentNetwork, mean: float = 5.0) -> CoagentNetwork:
    """``net`` with its actor's mean at ``mean`` in every state (the bias weight)."""
    with torch.no_grad():
        net.nodes["agent"].weight.zero_()
        net.nodes["agent"].weight[..., -1] = mean
    return net


def test_a_network_set_up_without_an_action_space_is_checked_by_the_trainer(tmp_path):
    env = make_vector_env("coagents-test/BoxRecorder-v0", 1)
    settings = TrainerSettings(episodes=1, progress=False)
    try:
        wrong = gaussian_net(2).setup(UNIT_OBS)
        with pytest.raises(ValueError, match=r"network output 'agent': its output is real \(2,\)"):
            Trainer(wrong, env, tmp_path / "wrong", settings, tensorboard=False)
        with pytest.warns(ActionBoundsWarning, match="declared \\[-inf, inf\\], the space's"):
            Trainer(gaussian_net().setup(UNIT_OBS), env, tmp_path, settings, tensorboard=False)
        assert env.env.envs[0].unwrapped.received == []  # (refused before any step)
    finally:
        env.close()


def test_training_and_greedy_evaluation_step_the_env_with_clipped_actions(tmp_path):
    """An unbounded actor with its mean at 5 (sigma 0.01: every draw above 4.9) on
    ``Box(-1, 1)``: the env gets 1.0 at every step, in training and in greedy evaluation,
    so each 4-step episode returns -4 (unclipped, about -100); the learner's own output,
    which the checkpoint holds, stays near 5."""
    env = make_vector_env("coagents-test/BoxRecorder-v0", 2)
    with pytest.warns(ActionBoundsWarning):
        net = far_mean(gaussian_net().setup(UNIT_OBS, env.single_action_space, batch_size=2))
    settings = TrainerSettings(
        episodes=2, progress=False, eval_every=1, eval_episodes=1, checkpoint_every=0
    )
    with pytest.warns(ActionBoundsWarning):
        trainer = Trainer(net, env, tmp_path, settings, tensorboard=False)
    trainer.run()
    assert received(env).shape == (2, 2 * 4)  # (a scalar Box: actions of shape ())
    assert (received(env) == 1.0).all()
    assert received(trainer.eval_env).shape == (2, 2 * 4)  # two rounds of one episode
    assert (received(trainer.eval_env) == 1.0).all()
    assert [r["return"] for r in read_metrics(tmp_path)] == [-4.0] * 4
    assert [r["return"] for r in read_metrics(tmp_path / "eval")] == [-4.0] * 4
    action = read_checkpoint(tmp_path, "cpu")["state"]["action"]
    assert bool((action > 4.9).all())


def _learning_run(path, settings, resume=False):
    env = make_vector_env("coagents-test/BoxRecorder-v0", 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ActionBoundsWarning)
        net = gaussian_net(alpha=0.05, alpha_sigma=0.05, sigma=1.0, critic_alpha=0.1)
        net = far_mean(net.setup(UNIT_OBS, env.single_action_space, batch_size=2, seed=3), 0.8)
        Trainer(net, env, path, settings, tensorboard=False).run(resume=resume)
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(path)]


def test_a_run_of_clipped_actions_resumes_exactly(tmp_path):
    """A learning unbounded actor whose draws often exceed the bound of 1 (mean 0.8, sigma
    1): stopped after 3 episodes and resumed, the table equals an uninterrupted run's."""
    settings = dict(episodes=6, progress=False, checkpoint_every=0)
    whole = _learning_run(tmp_path / "whole", TrainerSettings(**settings))
    _learning_run(tmp_path / "part", TrainerSettings(**settings, stop_after_episodes=3))
    resumed = _learning_run(tmp_path / "part", TrainerSettings(**settings), resume=True)
    assert resumed == whole and len(whole) == 12
    # every step cost a^2 <= 1 (clipped), and some steps were clipped: a return of -4
    # needs every action at a bound, and draws of N(0.8, 1) exceed 1 about 42% of the time
    returns = [r["return"] for r in whole]
    assert all(-4.0 <= g < 0.0 for g in returns)
    assert max(g for g in returns) > -4.0


# -- train.py: a network config of the user's own ---------------------------------------------
UNBOUNDED_NETWORK = """\
_target_: coagents.network.CoagentNetwork
output: agent
nodes:
  basis:
    module: {_target_: coagents.nodes.BasisNode, kind: fourier, order: 1}
    inputs: [obs]
  critic:
    module: {_target_: coagents.units.TDCritic, alpha: 0.0}
    inputs: [basis]
  agent:
    module:
      _target_: coagents.units.GaussianActor
      n_units: 1
      sigma: 10.0
      learn_sigma: false
      alpha: 0.0
    inputs: [basis]
    critic: critic
"""


def test_train_py_says_so_in_train_log_and_the_env_charges_clipped_forces(tmp_path):
    """``env=mountain_car_continuous network=<a config of one's own>`` whose actor has no
    bounds (sigma 10): one line in train.log names the node and both bounds, and every
    step charges at most 0.1 (a force clipped to [-1, 1]), so the 50-step episode returns
    at least -5 (unclipped, about -0.1 * 100 per step: near -500)."""
    conf = tmp_path / "conf" / "network"
    conf.mkdir(parents=True)
    (conf / "unbounded_gaussian.yaml").write_text(UNBOUNDED_NETWORK)
    run = tmp_path / "run"
    result = train(
        "--config-dir", str(tmp_path / "conf"),
        "env=mountain_car_continuous", "network=unbounded_gaussian", "logger=quiet",
        "trainer.episodes=1", "trainer.episode_step_cap=50", "trainer.checkpoint_every=0",
        f"hydra.run.dir={run}",
    )  # fmt: skip
    log = (run / "train.log").read_text()
    lines = [line for line in log.splitlines() if "its declared bounds" in line]
    assert len(lines) == 1, log  # (the trainer's check says nothing more)
    assert lines[0].startswith("[train] warning: network: network output 'agent':")
    assert "entry 0: declared [-inf, inf], the space's [-1, 1]" in lines[0]
    assert "ActionBoundsWarning" not in result.stderr  # (no Python warning besides)
    (row,) = read_metrics(run)
    assert row["steps"] == 50 and -5.0 - 1e-4 <= row["return"] < 0.0
