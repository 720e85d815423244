"""Greedy mode (``eval()``) for every node, and trials taken out of a batched network.

Greedy mode: the most likely output of each node (argmax for Q units, the
likelier value for actors), no run-time draws, no state changed, ``learn``
refused; ``train()`` resumes exactly. ``select_trials`` / ``trial``: the
chosen replicas as a network of their own that acts as they did.
"""

from __future__ import annotations

import copy
import io

import pytest
import torch
from gymnasium import spaces

from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Concat, Multiplexer, RandomFeatures
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from tests.helpers import build_node

pytestmark = pytest.mark.usefixtures("both_kernels")  # native and eager paths

F = torch.tensor
OBS = spaces.Box(-1.0, 1.0, (3,))


def test_greedy_q_units_take_the_first_maximum_and_change_nothing():
    q = build_node(QLambda(3, 3, epsilon=1.0), 1, batch_size=2)  # always explores in training
    # Q(x, .) = bias weights: unit 0 prefers 2, unit 1 ties 0 and 1 (first: 0), unit 2 prefers 1
    bias = F([[0.0, 0.0, 1.0], [0.5, 0.5, 0.0], [0.0, 2.0, -1.0]]).flatten()
    q.weight.data[:, -1, :] = bias
    q.act(torch.zeros(2, 1))
    q.act(torch.zeros(2, 1))
    before = {k: v.clone() for k, v in q.state_dict().items()}
    q.eval()
    assert q.act(torch.zeros(2, 1)).tolist() == [[2, 0, 1]] * 2
    after = q.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(RuntimeError, match="greedy \\(eval\\) mode.*call train\\(\\)"):
        q.learn(torch.zeros(2), torch.zeros(2, dtype=torch.bool))
    q.train()
    q.learn(torch.zeros(2), torch.zeros(2, dtype=torch.bool))


def test_greedy_actors_output_their_likelier_values():
    bern = build_node(BernoulliActor(3), 1)
    bern.weight.copy_(F([[[1.0, -0.5], [-1.0, 0.2], [0.5, -0.5]]]))  # logits at x=1: .5, -.8, 0
    bern.eval()
    assert bern.act(F([[1.0]])).tolist() == [[1, 0, 0]]  # p = 1/2 exactly: 0
    soft = build_node(SoftmaxActor(2, 3, temperature=0.1), 0)
    soft.weight.copy_(F([[[[0.0], [2.0], [1.0]], [[3.0], [3.0], [-1.0]]]]))
    soft.eval()
    assert soft.act().tolist() == [[1, 0]]  # unit 1: tie, the first
    critic = build_node(TDCritic(), 1)
    critic.weight.copy_(F([[2.0, 1.0]]))
    critic.eval()
    assert critic.act(F([[3.0]])).tolist() == [[7.0]]
    coins = build_node(RandomFeatures(4, kind="coin"), 1).eval()
    assert coins.act(F([[0.3]])).tolist() == [[0, 0, 0, 0]]


def network(batch_size=4, seed=0):
    nodes = {
        "basis": Wire(BasisNode("fourier", order=2), ["obs"]),
        "features": Wire(QLambda(12, 2, alpha=0.1, init_std=1.0, epsilon=0.2), ["basis"]),
        "state": Wire(Concat(), ["basis", "features"]),
        "critic": Wire(TDCritic(alpha=0.1), ["state"]),
        "agent": Wire(QLambda(1, 3, alpha=0.2, epsilon=0.2), ["state"]),
        "primitives": Wire(BernoulliActor((3, 2), alpha=0.5), ["state"], critic="critic"),
        "action": Wire(Multiplexer(), ["agent", "primitives"]),
    }
    return CoagentNetwork(
        nodes, output="action", apca={"k": 3, "groups": [["agent"], ["features", "primitives"]]}
    ).setup(OBS, spaces.MultiBinary(2), batch_size=batch_size, seed=seed)


def train(net, steps, seed=1):
    g = torch.Generator().manual_seed(seed)
    B = net.batch_size
    net.act(torch.rand(B, 3, generator=g) * 2 - 1)
    for _ in range(steps):
        net.act(torch.rand(B, 3, generator=g) * 2 - 1)
        net.learn(torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.1, None)
    return net


def test_greedy_network_draws_nothing_and_training_resumes_exactly():
    net = train(network(), 30)
    twin = copy.deepcopy(net)
    position = net.noise.state_dict()
    net.eval()
    g = torch.Generator().manual_seed(7)
    first = [net.act(torch.rand(4, 3, generator=g) * 2 - 1) for _ in range(5)]
    assert net.noise.state_dict()["position"] == position["position"]
    assert torch.equal(net.noise.generator.get_state(), position["generator"])
    again = torch.Generator().manual_seed(7)
    assert all(torch.equal(a, net(torch.rand(4, 3, generator=again) * 2 - 1)) for a in first)
    with pytest.raises(RuntimeError, match="greedy \\(eval\\) mode"):
        net.learn(torch.zeros(4), torch.zeros(4, dtype=torch.bool), None)
    net.train()
    train(net, 10, seed=3)
    train(twin, 10, seed=3)
    for key, value in twin.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(net.state_dict()[key], value), key


@pytest.mark.parametrize("index", [0, 2, 3])
def test_a_trial_taken_out_acts_as_it_did_inside(index):
    net = train(network(), 40)
    net.eval()
    one = net.trial(index)
    assert one.batch_size == 1 and not one.training
    for name in ("features", "critic", "agent", "primitives"):  # the same kernels
        assert one.kernels()[name] == net.kernels()[name]
    # per-unit hyperparameters and weights are the trial's
    for key, value in one.state_dict().items():
        if key.endswith(("alpha", "epsilon", "weight")):
            assert torch.equal(value[0], net.state_dict()[key][index]), key
    g = torch.Generator().manual_seed(11)
    for _ in range(20):
        obs = torch.rand(4, 3, generator=g) * 2 - 1
        assert torch.equal(one.act(obs[index : index + 1]), net.act(obs)[index : index + 1])


def test_select_trials_keeps_order_and_shared_buffers():
    net = train(network(), 20)
    net.eval()
    picked = net.select_trials([3, 1, 0, 2])  # the same batch size: a permutation
    assert picked.schedule.count == net.schedule.count
    basis = "nodes.basis.basis"
    for key, value in picked.state_dict().items():
        if key.startswith(basis):  # the basis's tensors are not per trial
            assert torch.equal(value, net.state_dict()[key])
    obs = torch.rand(4, 3) * 2 - 1
    assert torch.equal(picked.act(obs[[3, 1, 0, 2]]), net.act(obs)[[3, 1, 0, 2]])
    with pytest.raises(ValueError, match="trial index in \\[0, 4\\)"):
        net.select_trials([4])
    with pytest.raises(ValueError, match="non-empty list"):
        net.select_trials([])


def test_a_trial_state_round_trips_through_a_weights_only_file():
    net = train(network(), 25)
    one = net.trial(1)
    buffer = io.BytesIO()
    torch.save(one.state_dict(), buffer)
    buffer.seek(0)
    fresh = network(batch_size=1, seed=99)  # another seed: other weights until loaded
    fresh.load_state_dict(torch.load(buffer, weights_only=True))
    fresh.eval(), one.eval()
    obs = torch.rand(6, 3) * 2 - 1
    assert all(torch.equal(fresh.act(o[None]), one.act(o[None])) for o in obs)
    # and it learns on: the caches and the schedule came along
    fresh.train()
    fresh.act(obs[:1])
    fresh.learn(torch.ones(1), torch.zeros(1, dtype=torch.bool), None)


@pytest.mark.parametrize("kind", ["ks", "nac"])
def test_baselines_act_greedily_on_their_policy_and_refuse_to_learn(kind):
    from coagents.baselines import KohlStone, NaturalActorCritic

    learner = KohlStone(basis="identity") if kind == "ks" else NaturalActorCritic()
    learner.setup(spaces.Box(0.0, 1.0, (1,)), spaces.MultiBinary(3), batch_size=2)
    # theta over phi = [1, s]: logits at s = 0.5 are 0.5, -0.25 and 0 (p = 1/2: 0)
    theta = F([[[0.0, 1.0], [0.25, -1.0], [-1.0, 2.0]]]).expand(2, 3, 2)
    learner.policy.weight.copy_(theta)
    learner.act(torch.full((2, 1), 0.5))
    before = {k: v.clone() for k, v in learner.state_dict().items() if isinstance(v, torch.Tensor)}
    generator = learner.generator.get_state()
    learner.eval()
    assert learner.act(torch.full((2, 1), 0.5)).tolist() == [[1, 0, 0]] * 2
    assert torch.equal(learner.generator.get_state(), generator)  # no draws
    after = learner.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items())
    with pytest.raises(RuntimeError, match="greedy \\(eval\\) mode"):
        learner.learn(torch.zeros(2), torch.zeros(2, dtype=torch.bool), None)
