"""The network graph: wiring, validation, APCA(k), credit gating, state, no autograd."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces

from coagents.apca import APCASchedule
from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Concat, Multiplexer, RandomFeatures
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic

OBS = spaces.Box(0.0, math.sqrt(200), (20,))
ACT = spaces.MultiBinary(50)


def small_paper_nodes(n_features=40, n_primitives=4):
    """The paper's Figure 1 at a smaller size."""
    return {
        "scaled": Wire(BasisNode("identity"), ["obs"]),
        "features": Wire(QLambda(n_features, 2, alpha=0.05, init_std=0.3), ["scaled"]),
        "critic": Wire(TDCritic(alpha=0.01), ["features"]),
        "agent": Wire(QLambda(1, n_primitives, alpha=0.01), ["features"]),
        "primitives": Wire(
            BernoulliActor((n_primitives, 50), alpha=0.5, state_independent=True),
            ["features"],
            critic="critic",
        ),
        "action": Wire(Multiplexer(), ["agent", "primitives"]),
    }


def network(batch_size=2, seed=0, apca=None, **kw):
    return CoagentNetwork(
        small_paper_nodes(**kw),
        output="action",
        apca=apca,
        observation_space=OBS,
        action_space=ACT,
        batch_size=batch_size,
        seed=seed,
    )


def drive(net, steps, seed=0):
    g = torch.Generator().manual_seed(seed)
    B = net.batch_size
    outputs = [net.act(torch.rand(B, 20, generator=g) * 14)]
    for _ in range(steps):
        obs = torch.rand(B, 20, generator=g) * 14
        outputs.append(net.act(obs))
        net.learn(torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.05, None)
    return outputs


def test_outputs_are_sampled_actions_without_autograd():
    net = network()
    with torch.enable_grad():
        outputs = drive(net, 20)
    assert outputs[-1].shape == (2, 50) and outputs[-1].dtype == torch.long
    assert set(outputs[-1].unique().tolist()) <= {0, 1}
    for out in outputs:
        assert out.grad_fn is None and not out.requires_grad
    for name, p in net.named_parameters():
        assert p.grad is None and not p.requires_grad, name
    for name, b in net.named_buffers():
        assert b.grad_fn is None and not b.requires_grad, name


# (that ``learn`` applies every node's own rule, with the critic's TD error and the
# multiplexer's gates: tests/test_network_rules.py, against the nodes stepped by hand)


def test_batched_network_equals_separate_networks():
    batched = network(batch_size=3, seed=7)
    singles = [network(batch_size=1, seed=100 + b) for b in range(3)]
    for b, single in enumerate(singles):
        state = {
            k: (v[b : b + 1] if isinstance(v, torch.Tensor) and v.dim() > 0 else v)
            for k, v in batched.state_dict().items()
        }
        single.load_state_dict(state)
    g = torch.Generator().manual_seed(1)
    for step in range(26):
        obs = torch.rand(3, 20, generator=g) * 14
        reward, done = torch.randn(3, generator=g), torch.rand(3, generator=g) < 0.1
        noise = {
            name: torch.rand(batched.nodes[name].noise_shape(), generator=g)
            for name in ("features", "agent", "primitives")
        }
        out = batched.act(obs, noise=noise)
        if step:
            batched.learn(reward, done, None)
        for b, single in enumerate(singles):
            sl = slice(b, b + 1)
            single_out = single.act(obs[sl], noise={k: v[sl] for k, v in noise.items()})
            assert torch.equal(out[sl], single_out)
            if step:
                single.learn(reward[sl], done[sl], None)
    for b, single in enumerate(singles):
        for key, value in single.state_dict().items():
            if isinstance(value, torch.Tensor) and value.dim() > 0:
                torch.testing.assert_close(
                    batched.state_dict()[key][b : b + 1], value, atol=1e-6, rtol=1e-5, msg=key
                )


def test_state_dict_resumes_exactly():
    net = network(seed=3)
    drive(net, 15, seed=1)
    state = {
        k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in net.state_dict().items()
    }
    continued = drive(net, 15, seed=2)
    fresh = network(seed=99)
    fresh.load_state_dict(state)
    resumed = drive(fresh, 15, seed=2)
    for a, b in zip(continued, resumed, strict=True):
        assert torch.equal(a, b)
    for key, value in net.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, fresh.state_dict()[key]), key


def test_unselected_primitives_do_not_learn_with_credit_gating():
    net = network(batch_size=1)
    agent = net.nodes["agent"]
    agent.epsilon.fill_(0.0)
    agent.weight.zero_()
    agent.weight[0, -1, 2] = 1.0  # bias weight: always choose primitive 2
    agent.tie_break = "first"
    before = net.nodes["primitives"].weight.clone()
    drive(net, 20)
    after = net.nodes["primitives"].weight
    changed = (after != before).view(4, 50).any(-1)  # weight is [B, 4 * 50, 1]
    assert changed.tolist() == [False, False, True, False]


def test_apca_schedule_matches_algorithm_1():
    # k = 0: both learn at every count
    s0 = APCASchedule(k=0)
    assert all(s0.mask(c) == [True, True] for c in range(8))
    # k = 1: agent at even counts, coagent at odd counts
    s1 = APCASchedule(k=1)
    assert [s1.mask(c) for c in range(4)] == [[True, False], [False, True]] * 2
    # k = 3: blocks of three steps, agent first
    s3 = APCASchedule(k=3)
    agent = [s3.learns(0, c) for c in range(12)]
    assert agent == [True] * 3 + [False] * 3 + [True] * 3 + [False] * 3
    assert [s3.learns(1, c) for c in range(12)] == [not a for a in agent]
    # three groups, round-robin
    s = APCASchedule(k=2, n_groups=3)
    assert [s.active_group(c) for c in range(8)] == [0, 0, 1, 1, 2, 2, 0, 0]
    with pytest.raises(ValueError, match="k must be an integer >= 0"):
        APCASchedule(k=-1)


def test_learn_before_a_transition_is_an_error():
    net = network()
    net.act(torch.rand(2, 20))
    with pytest.raises(RuntimeError, match="learn\\(\\) needs a transition"):
        net.learn(torch.zeros(2), torch.zeros(2, dtype=torch.bool), None)


def test_apca_k1_alternates_which_group_learns():
    net = network(batch_size=1, apca={"k": 1, "groups": [["agent"], ["features", "primitives"]]})
    g = torch.Generator().manual_seed(0)
    net.act(torch.rand(1, 20, generator=g) * 14)
    for count in range(6):
        agent_before = net.nodes["agent"].weight.clone()
        features_before = net.nodes["features"].weight.clone()
        critic_before = net.nodes["critic"].weight.clone()
        net.act(torch.rand(1, 20, generator=g) * 14)
        net.learn(torch.tensor([1.0]), torch.tensor([False]), None)
        agent_learned = not torch.equal(agent_before, net.nodes["agent"].weight)
        features_learned = not torch.equal(features_before, net.nodes["features"].weight)
        assert agent_learned == (count % 2 == 0), count
        assert features_learned == (count % 2 == 1), count
        assert not torch.equal(critic_before, net.nodes["critic"].weight)  # critics always
    assert net.schedule.count == 6


def test_a_network_is_a_node_of_a_bigger_network():
    """A nested network acts and learns exactly as its nodes wired flat into the outer one."""

    def outer(nested: bool):
        features = QLambda(8, 2, alpha=0.1, init_std=0.3)
        if nested:
            inner = CoagentNetwork({"features": Wire(features, ["obs"])}, output="features")
            first = {
                "scaled": Wire(BasisNode("identity"), ["obs"]),
                "inner": Wire(inner, ["scaled"]),
            }
        else:
            first = {
                "scaled": Wire(BasisNode("identity"), ["obs"]),
                "inner": Wire(features, ["scaled"]),
            }
        return CoagentNetwork(
            {
                **first,
                "both": Wire(Concat(), ["inner", "scaled"]),
                "critic": Wire(TDCritic(alpha=0.01), ["both"]),
                "agent": Wire(SoftmaxActor(1, 3, alpha=0.1), ["both"], critic="critic"),
            },
            output="agent",
            observation_space=OBS,
            action_space=spaces.Discrete(3),
            batch_size=2,
        )

    nested, flat = outer(True), outer(False)
    assert nested.specs["both"].shape == (28,)
    assert "inner.nodes.features.weight" in nested.nodes.state_dict()
    before = nested.nodes["inner"].nodes["features"].weight.clone()
    g = torch.Generator().manual_seed(0)
    for step in range(12):
        obs = torch.rand(2, 20, generator=g) * 14
        # the agent's draws given; the features draw theirs from the shared stream
        # (a nested network draws its own), at the same positions in both networks
        agent_noise = {"agent": torch.rand(2, 1, 1, generator=g)}
        assert torch.equal(nested.act(obs, noise=agent_noise), flat.act(obs, noise=agent_noise))
        if step:
            reward, done = torch.randn(2, generator=g), torch.rand(2, generator=g) < 0.1
            signals = nested.learn(reward, done, None)
            assert torch.equal(signals["critic"], flat.learn(reward, done, None)["critic"])
    flat_state = flat.state_dict()
    for key, value in nested.state_dict().items():
        if isinstance(value, torch.Tensor):
            key_flat = key.replace("inner.nodes.features", "inner")
            torch.testing.assert_close(value, flat_state[key_flat], atol=0, rtol=0, msg=key)
    assert not torch.equal(before, nested.nodes["inner"].nodes["features"].weight)


def test_random_features_never_change():
    net = CoagentNetwork(
        {
            "scaled": Wire(BasisNode("identity"), ["obs"]),
            "features": Wire(RandomFeatures(30), ["scaled"]),
            "critic": Wire(TDCritic(alpha=0.01), ["features"]),
            "agent": Wire(QLambda(1, 4, alpha=0.01), ["features"]),
            "primitives": Wire(
                BernoulliActor((4, 50), state_independent=True), [], critic="critic"
            ),
            "action": Wire(Multiplexer(), ["agent", "primitives"]),
        },
        output="action",
        observation_space=OBS,
        action_space=ACT,
        batch_size=2,
    )
    before = net.nodes["features"].weight.clone()
    obs = torch.rand(2, 20) * 14
    first = net.nodes["features"].act(net.nodes["scaled"].act(obs))
    drive(net, 20)
    assert torch.equal(before, net.nodes["features"].weight)
    assert torch.equal(first, net.nodes["features"].act(net.nodes["scaled"].act(obs)))


# -- bad specs ------------------------------------------------------------------------


def build(nodes, output="action", action_space=ACT, **kw):
    return CoagentNetwork(
        nodes, output=output, observation_space=OBS, action_space=action_space, **kw
    )


def test_unknown_input_names_the_node():
    nodes = small_paper_nodes()
    nodes["agent"].inputs = ["featurez"]
    with pytest.raises(ValueError, match="node 'agent': unknown input 'featurez'"):
        build(nodes)


def test_cycle_is_reported():
    nodes = small_paper_nodes()
    nodes["features"].inputs = ["agent"]
    with pytest.raises(ValueError, match="cycle through nodes.*agent.*features"):
        build(nodes)


def test_a_critic_that_reads_an_actor_it_serves_is_refused_with_the_path():
    # no cycle of inputs: the critic edge closes it (it had been reported as "a cycle
    # through nodes [...]" of every node on the way, with nothing to say why)
    nodes = small_paper_nodes()
    nodes["critic"] = Wire(TDCritic(), ["action"])
    with pytest.raises(
        ValueError,
        match=r"node 'primitives' learns from critic 'critic', but 'critic' reads its output "
        r"\(primitives -> action -> critic\), so the inputs have no cycle",
    ):
        build(nodes)
    nodes = small_paper_nodes()  # a cycle of inputs stays a cycle
    nodes["features"].inputs = ["agent"]
    nodes["critic"] = Wire(TDCritic(), ["action"])
    with pytest.raises(ValueError, match=r"the network has a cycle through nodes"):
        build(nodes)


def test_a_gating_multiplexer_over_nested_networks_is_refused():
    # a nested network's learn ignored the gates: its unselected units learned from every
    # step, while the same units wired flat did not
    def sub():
        return CoagentNetwork(
            {"c": Wire(TDCritic(), ["obs"]), "b": Wire(BernoulliActor(3), ["obs"], critic="c")},
            "b",
        )

    def nodes(gate_credit):
        return {
            "sel": Wire(QLambda(1, 2), ["obs"]),
            "s0": Wire(sub(), ["obs"]),
            "s1": Wire(sub(), ["obs"]),
            "mux": Wire(Multiplexer(gate_credit=gate_credit), ["sel", "s0", "s1"]),
        }

    said = r"node 'mux' \(Multiplexer, gate_credit=True\): its source 's0' is a nested Coag"
    with pytest.raises(ValueError, match=said + r"entNetwork.*set gate_credit=False"):
        CoagentNetwork(nodes(True), "mux")
    assert CoagentNetwork(nodes(False), "mux").setup(spaces.Box(-1.0, 1.0, (2,))).output


def test_shape_mismatch_names_the_node():
    nodes = small_paper_nodes()
    nodes["critic"] = Wire(TDCritic(in_features=999), ["features"])
    with pytest.raises(
        ValueError, match="node 'critic': in_features=999 but its inputs provide 40"
    ):
        build(nodes)


def test_action_space_mismatch():
    with pytest.raises(ValueError, match="output 'action'.*binary \\(40,\\)"):
        build(small_paper_nodes(), action_space=spaces.MultiBinary(40))


def test_multiplexer_selector_must_match_the_sources():
    nodes = small_paper_nodes()
    nodes["agent"] = Wire(QLambda(1, 3), ["features"])
    with pytest.raises(ValueError, match="node 'action'.*selector takes 3 values but there are 4"):
        build(nodes)


def test_actor_without_critic_is_rejected():
    nodes = small_paper_nodes()
    nodes["primitives"].critic = None
    with pytest.raises(ValueError, match="node 'primitives'.*wired to no critic"):
        build(nodes)


def test_critic_wired_to_a_self_signalling_unit_is_rejected():
    nodes = small_paper_nodes()
    nodes["agent"].critic = "critic"
    with pytest.raises(ValueError, match="node 'agent'.*computes its own learning signal"):
        build(nodes)


def test_critic_must_be_a_critic():
    nodes = small_paper_nodes()
    nodes["primitives"].critic = "agent"
    with pytest.raises(ValueError, match="critic 'agent' is a QLambda, not a critic"):
        build(nodes)


def test_bad_apca_groups():
    with pytest.raises(ValueError, match="apca.groups\\[1\\]: unknown node 'feat'"):
        build(small_paper_nodes(), apca={"k": 1, "groups": [["agent"], ["feat"]]})
    with pytest.raises(ValueError, match="is a critic"):
        build(small_paper_nodes(), apca={"k": 1, "groups": [["agent"], ["critic"]]})


def test_apca_k_that_is_not_an_integer_and_groups_that_are_not_lists_are_refused():
    # int() had made k=2.5 APCA(2) and k=True APCA(1), silently; a group given as a name
    # was split into its letters ("agent" -> unknown node 'a'), or, for one-letter names,
    # taken as a group of that node
    groups = [["agent"], ["features", "primitives"]]
    for k in (2.5, "3", True, None):
        with pytest.raises(ValueError, match=f"apca: k must be an integer >= 0, got {k!r}"):
            build(small_paper_nodes(), apca={"k": k, "groups": groups})
    with pytest.raises(TypeError, match=r"apca.groups\[0\] must be a list of node names, "
                       r"got 'agent'"):  # fmt: skip
        build(small_paper_nodes(), apca={"k": 1, "groups": ["agent", "features"]})
    with pytest.raises(TypeError, match=r"apca.groups must be a list of lists"):
        build(small_paper_nodes(), apca={"k": 1, "groups": "agent"})
    assert build(small_paper_nodes(), apca={"k": np.int64(3), "groups": groups}).schedule.k == 3


def test_apca_with_nothing_to_alternate_is_an_error_that_names_the_fix():
    """APCA(k > 0) needs two groups or more: never a silent APCA(0)."""
    fix = r"give two groups or more, e.g. apca=\{'k': 2, 'groups': \[\[agent nodes\]"
    for apca in ({"k": 2}, {"k": 2, "groups": []}, {"k": 2, "groups": None}):
        with pytest.raises(ValueError, match=r"k=2 makes groups.*apca has no groups.*" + fix):
            build(small_paper_nodes(), apca=apca)
    with pytest.raises(ValueError, match=r"apca has one group, \['agent'\].*" + fix):
        build(small_paper_nodes(), apca={"k": 2, "groups": [["agent"]]})
    with pytest.raises(ValueError, match=r"APCASchedule\(k=1\) says how long each turn lasts"):
        build(small_paper_nodes(), apca=APCASchedule(k=1))
    # the learners are named, to choose the groups from
    with pytest.raises(ValueError, match=r"from \['agent', 'features', 'primitives'\]"):
        build(small_paper_nodes(), apca={"k": 1})
    with pytest.raises(ValueError, match=r"apca.groups\[1\] is empty"):
        build(small_paper_nodes(), apca={"k": 1, "groups": [["agent"], []]})
    # what is allowed: APCA(0) in any of its forms, and two groups or more
    for apca in (None, {"k": 0}, APCASchedule(k=0), {"k": 0, "groups": [["agent"]]}):
        assert build(small_paper_nodes(), apca=apca).schedule.k == 0
    net = build(small_paper_nodes(), apca={"k": 2, "groups": [["agent"], ["features"]]})
    assert net.schedule.n_groups == 2


def test_bad_hyperparameter_names_the_node_and_key():
    nodes = small_paper_nodes()
    nodes["features"] = Wire(QLambda(10, 2, lam=1.5), ["scaled"])
    with pytest.raises(ValueError, match="features.lam: values must lie in \\[0.0, 1.0\\]"):
        build(nodes)


def test_unknown_node_keys_and_module_types():
    with pytest.raises(ValueError, match="node 'x': unknown keys \\['input'\\]"):
        build({"x": {"module": QLambda(1, 2), "input": ["obs"]}}, output="x")
    with pytest.raises(TypeError, match="node 'x': module must be a coagents node"):
        build({"x": {"module": torch.nn.Linear(2, 2), "inputs": ["obs"]}}, output="x")


def test_random_features_kinds():
    with pytest.raises(ValueError, match="kind must be one of"):
        RandomFeatures(10, kind="gaussian")
    assert RandomFeatures(10, kind="coin").stochastic
    assert not RandomFeatures(10).stochastic
    coin = RandomFeatures(4, kind="coin")
    net = CoagentNetwork({"f": Wire(coin, ["obs"])}, output="f")
    net.setup(spaces.Box(0.0, 1.0, (3,)), spaces.MultiBinary(4), batch_size=2)
    noise = torch.tensor([[0.1, 0.6, 0.49, 0.5], [0.9, 0.0, 0.7, 0.2]])
    out = net.act(torch.zeros(2, 3), noise={"f": noise})
    assert out.tolist() == [[1, 0, 1, 0], [0, 1, 0, 1]]


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=CUDA)])
def test_paper_network_stays_on_its_device_updates_and_resumes(device):
    """``device=``: every tensor of the paper network lives there; it updates and resumes exactly.

    (What the updates are is tested by hand in test_units_rules.py and
    test_network_rules.py; here: that every learning node is updated on the device.)
    """
    from coagents.bench import paper_setup, run_steps

    env, net = paper_setup(4, device)
    before = {k: v.clone() for k, v in net.state_dict().items() if torch.is_tensor(v)}
    assert all(v.device.type == device for v in before.values())
    action = net.act(env.reset(seed=0))
    action = run_steps(env, net, action, 50)
    assert action.device.type == device and action.shape == (4, 50)
    assert set(action.unique().tolist()) <= {0, 1}
    for node in ("features", "critic", "agent", "primitives"):
        weight = net.graph[node].module.weight
        assert weight.device.type == device
        assert not torch.equal(weight, before[f"nodes.{node}.weight"]), f"{node} was not updated"
    assert all(p.grad is None for p in net.parameters())
    state = net.state_dict()
    _, resumed = paper_setup(4, device)
    resumed.load_state_dict(state)
    obs = env.reset(seed=1)
    torch.testing.assert_close(resumed.act(obs), net.act(obs), atol=0, rtol=0)
