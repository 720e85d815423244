"""The PyTorch-shaped surface: top-level imports, net(obs), one name per concept, dtype, state."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from gymnasium import spaces

import coagents
from coagents.network import CoagentNetwork, Wire
from coagents.units import QLambda, TDCritic

OBS = spaces.Box(-1.0, 1.0, (3,))


def small(**kw):
    return CoagentNetwork(
        {
            "features": Wire(QLambda(5, 2, init_std=1.0), ["obs"]),
            "critic": Wire(TDCritic(), ["features"]),
            "agent": Wire(QLambda(1, 3), ["features"]),
        },
        output="agent",
        unused="allow",  # (the critic learns beside the agent, which does not read it)
        **kw,
    )


def test_public_classes_import_from_the_top_level():
    from coagents import (  # noqa: F401  (the import is the test)
        APCASchedule,
        BasisNode,
        BernoulliActor,
        CoagentNetwork,
        GenericNetwork,
        KohlStone,
        LogUniform,
        Multiplexer,
        NaturalActorCritic,
        Node,
        QLambda,
        SoftmaxActor,
        TDCritic,
        Wire,
        make_vector_env,
    )

    assert coagents.CoagentNetwork is CoagentNetwork and coagents.Wire is Wire
    assert coagents.Node is coagents.node.Node  # the node base class: the only Node
    assert coagents.__all__ == sorted(coagents._EXPORTS)
    assert set(coagents.__all__) <= set(dir(coagents))
    for name in coagents.__all__:
        assert getattr(coagents, name) is not None, name
    with pytest.raises(AttributeError, match="has no attribute 'Nope'"):
        coagents.Nope  # noqa: B018


def test_import_coagents_loads_no_torch_module_until_used():
    code = "import sys, coagents; print('coagents.network' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_old_name_of_wire_says_what_it_became():
    with pytest.raises(ImportError, match="renamed coagents.network.Wire"):
        from coagents.network import Node  # noqa: F401


def test_calling_a_network_is_act():
    a, b = small().setup(OBS, batch_size=2, seed=1), small().setup(OBS, batch_size=2, seed=1)
    obs = torch.rand(2, 3) * 2 - 1
    for _ in range(3):
        assert torch.equal(a(obs), b.act(obs))
    critic = a.nodes["critic"].eval()  # nodes too: node(inputs) is node.act(inputs)
    features = torch.randint(0, 2, (2, 5))
    assert torch.equal(critic(features), critic.act(features))


def test_dtype_and_device_follow_to():
    net = small().setup(OBS, batch_size=2)
    assert net.dtype == torch.float32 and net.device == torch.device("cpu")
    net.act(torch.zeros(2, 3))
    net.double()
    assert net.dtype == torch.float64
    assert net.noise.dtype == torch.float64 and net.noise.source == "torch"
    tensors = [t for t in net.state_dict().values() if isinstance(t, torch.Tensor)]
    assert all(t.dtype == torch.float64 for t in tensors if t.is_floating_point())
    net.act(torch.zeros(2, 3, dtype=torch.float64))
    net.learn(torch.zeros(2, dtype=torch.float64), torch.zeros(2, dtype=torch.bool), None)
    net.float()
    assert net.dtype == torch.float32


def test_state_dict_before_setup_is_an_error():
    net = small()
    with pytest.raises(RuntimeError, match="not set up.*call setup"):
        net.state_dict()
    with pytest.raises(RuntimeError, match="set the network up first"):
        net.load_state_dict({})
    net.setup(OBS, batch_size=1)
    assert "nodes.agent.weight" in net.state_dict()


def _learners():
    """Every learner ``train.py`` can build, unbuilt: ``(name, learner)``."""
    from coagents.baselines import KohlStone, NaturalActorCritic, RandomPolicy

    net = CoagentNetwork({"q": Wire(QLambda(1, 2), ["obs"])}, "q")
    return [("network", net), ("K&S", KohlStone()), ("NAC", NaturalActorCritic()),
            ("random", RandomPolicy())]  # fmt: skip


@pytest.mark.parametrize("bad", [0, -1, 2.0, True, "4"])
def test_every_learner_refuses_a_bad_batch_size_naming_it(bad):
    for name, learner in _learners():
        with pytest.raises(ValueError, match=f"batch_size must be an int >= 1, got {bad!r}"):
            learner.setup(OBS, spaces.Discrete(2), batch_size=bad)
        assert learner.setup(OBS, spaces.Discrete(2), batch_size=3) is learner, name
