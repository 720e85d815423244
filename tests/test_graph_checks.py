"""The same wiring mistake gets the same error from YAML and from Python.

Each mistake is made once in a spec that both paths read: as YAML text it goes
the way ``train.py`` takes a config (:func:`coagents.config.validate`, then
:func:`coagents.experiment.build_learner`), and as ``Wire`` objects it goes to
``CoagentNetwork(...).setup(...)``, as a user writes it in Python. The graph is
checked in one place, the network itself, so both paths refuse a mistake with
the same message (the YAML one after the key ``network``), naming the node.
A node with no path to the output is the one difference in kind: a config
refuses it, Python warns with the same words (``unused``).
"""

from __future__ import annotations

import copy
import importlib
import warnings
from types import SimpleNamespace

import pytest
import yaml
from gymnasium import spaces
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from coagents.config import register_configs, validate
from coagents.errors import ConfigError
from coagents.experiment import build_learner
from coagents.hyper import Choice, Uniform
from coagents.network import CoagentNetwork, UnusedNodeWarning, Wire, unused_nodes
from coagents.nodes import BasisNode
from coagents.units import QLambda
from tests.helpers import ROOT, train

OBS = spaces.Box(-1.0, 1.0, (2,))
ACT = spaces.Discrete(3)
PATHS = ["yaml", "python"]


def spec() -> dict:
    """A small actor-critic network, as ``{name: {module: (target, kwargs), inputs, critic}}``."""
    return {
        "basis": {"module": ("coagents.nodes.BasisNode", {"kind": "fourier"}), "inputs": ["obs"]},
        "features": {
            "module": ("coagents.units.QLambda", {"n_units": 4, "n_actions": 2}),
            "inputs": ["basis"],
        },
        "critic": {"module": ("coagents.units.TDCritic", {}), "inputs": ["features"]},
        "agent": {
            "module": ("coagents.units.SoftmaxActor", {"n_units": 1, "n_actions": 3}),
            "inputs": ["features"],
            "critic": "critic",
        },
    }


def as_yaml(nodes: dict, output: str, extra: dict) -> str:
    network = {"_target_": "coagents.network.CoagentNetwork", "output": output, **extra}
    network["nodes"] = {
        name: {"module": {"_target_": e["module"][0], **e["module"][1]}}
        | {k: v for k, v in e.items() if k != "module"}
        for name, e in nodes.items()
    }
    return yaml.safe_dump(network, sort_keys=False)


@pytest.fixture(scope="module")
def composed():
    register_configs()  # (train.py's schema, as train.py registers it)
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=["env=mountain_car", "trainer.trials=2"])


def build(path: str, composed, nodes: dict, output: str = "agent", **extra):
    """The network of ``nodes`` built along ``path``: ``yaml`` or ``python``."""
    if path == "yaml":
        cfg = copy.deepcopy(composed)
        cfg.network = OmegaConf.create(as_yaml(nodes, output, extra))
        validate(cfg)
        env = SimpleNamespace(single_observation_space=OBS, single_action_space=ACT)
        return build_learner(cfg, env)
    wires = {}
    for name, entry in nodes.items():
        target, kwargs = entry["module"]
        module, _, cls = target.rpartition(".")
        unit = getattr(importlib.import_module(module), cls)(**kwargs)
        # (inputs as written: a user's Wire gets exactly what the YAML entry says)
        wires[name] = Wire(unit, entry.get("inputs", []), entry.get("critic"))
    return CoagentNetwork(wires, output, **extra).setup(OBS, ACT, batch_size=2)


def mistake(edit, output="agent", **extra):
    nodes = spec()
    edit(nodes)
    return nodes, output, extra


def extra_critic(nodes):
    nodes["extra"] = {"module": ("coagents.units.TDCritic", {}), "inputs": ["basis"]}


def renamed(old, new):
    def edit(nodes):
        nodes[new] = nodes.pop(old)
        for entry in nodes.values():
            entry["inputs"] = [new if i == old else i for i in entry["inputs"]]

    return edit


def with_multiplexer(nodes):  # a selector of 3 values over 2 sources
    nodes["p0"] = {"module": ("coagents.units.QLambda", {"n_actions": 3}), "inputs": ["features"]}
    nodes["p1"] = {"module": ("coagents.units.QLambda", {"n_actions": 3}), "inputs": ["features"]}
    nodes["action"] = {
        "module": ("coagents.nodes.Multiplexer", {}),
        "inputs": ["agent", "p0", "p1"],
    }


def hyper(**kwargs):
    return lambda nodes: nodes["agent"]["module"][1].update(kwargs)


def wiring(**kwargs):
    return lambda nodes: nodes["agent"].update(kwargs)


NAN = float("nan")

#: (mistake, the message both paths give, the Python error's type). Where the two
#: paths gave different errors before these checks moved into CoagentNetwork, the
#: comment says what each did.
GRAPH_MISTAKES = {
    # YAML: "network.nodes.critic: no path to the output" (the critic, now unread)
    "misspelt critic": (
        mistake(wiring(critic="critc")),
        r"node 'agent': unknown critic 'critc'; did you mean 'critic'\?",
        ValueError,
    ),
    "misspelt input": (
        mistake(wiring(inputs=["featurs"])),
        r"node 'agent': unknown input 'featurs'; did you mean 'features'\?",
        ValueError,
    ),
    # YAML: "unknown input 'f'" (the string split into letters); Python: a TypeError
    "inputs a string": (
        mistake(wiring(inputs="features")),
        r"node 'agent': inputs must be a list of node names, got 'features'",
        TypeError,
    ),
    # YAML: "network.nodes.basis: no path to the output"; Python: "a cycle through nodes
    # ['agent', 'critic', 'features']", which did not say which one
    "node wired to itself": (
        mistake(lambda nodes: nodes["features"].update(inputs=["features"])),
        r"cycle through nodes .*: node 'features' reads its own output",
        ValueError,
    ),
    "cycle": (
        mistake(lambda nodes: nodes["features"].update(inputs=["agent"])),
        r"cycle through nodes \['agent', 'critic', 'features'\]: "
        r"features -> critic -> agent -> features \(each reads the one before it",
        ValueError,
    ),
    # YAML: "network.nodes.x: no path to the output"
    "cycle apart from the output": (
        mistake(
            lambda nodes: nodes.update(
                x={"module": ("coagents.units.QLambda", {}), "inputs": ["y"]},
                y={"module": ("coagents.units.QLambda", {}), "inputs": ["x"]},
            )
        ),
        r"cycle through nodes \['x', 'y'\]: (x -> y -> x|y -> x -> y)",
        ValueError,
    ),
    # YAML: "network.nodes.critic: no path to the output"
    "critic that is no critic": (
        mistake(wiring(critic="features")),
        r"node 'agent': critic 'features' is a QLambda, not a critic",
        ValueError,
    ),
    # YAML: "network.nodes.critic: no path to the output"
    "actor without a critic": (
        mistake(lambda nodes: nodes["agent"].pop("critic")),
        r"node 'agent' \(SoftmaxActor\) learns from a broadcast TD error but is wired to no "
        r"critic",
        ValueError,
    ),
    "critic reading its actor": (
        mistake(lambda nodes: nodes["critic"].update(inputs=["agent"])),
        r"node 'agent' learns from critic 'critic', but 'critic' reads its output "
        r"\(agent -> critic\)",
        ValueError,
    ),
    "critic for a self-signalling node": (
        mistake(lambda nodes: nodes["features"].update(critic="critic")),
        r"node 'features' \(QLambda\) computes its own learning signal; it cannot take a TD "
        r"error from critic 'critic'",
        ValueError,
    ),
    # YAML: "network.nodes.obs: no path to the output"
    "node named obs": (
        mistake(lambda nodes: nodes.update(obs=nodes.pop("basis"))),
        r"'obs' names the network input and cannot be a node name",
        ValueError,
    ),
    # both: torch's KeyError, naming no node
    "dotted node name": (
        mistake(renamed("basis", "the.basis")),
        r"node name 'the.basis': a node name must be non-empty and contain no '.'",
        ValueError,
    ),
    "output missing": (
        mistake(lambda nodes: None, output="agnet"),
        r"output 'agnet' is not a node \(nodes: \[.*\]\); did you mean 'agent'\?",
        ValueError,
    ),
    "output of the wrong kind": (
        mistake(hyper(n_actions=4)),
        r"network output 'agent': its output is discrete\(4\) \(1,\) but the action space "
        r"Discrete\(3\) needs one discrete value in \[0, 3\)",
        ValueError,
    ),
    "shape mismatch": (
        mistake(lambda nodes: nodes["features"]["module"][1].update(in_features=7)),
        r"node 'features': in_features=7 but its inputs provide 3 features",
        ValueError,
    ),
    "multiplexer selector out of range": (
        mistake(with_multiplexer, output="action"),
        r"node 'action' \(Multiplexer\): the selector takes 3 values but there are 2 sources",
        ValueError,
    ),
    "hyperparameter out of range": (
        mistake(hyper(gamma=2.0)),
        r"agent.gamma: values must lie in \[0.0, 1.0\]",
        ValueError,
    ),
    "unknown APCA node": (
        mistake(lambda nodes: None, apca={"k": 1, "groups": [["agent"], ["featurs"]]}),
        r"apca.groups\[1\]: unknown node 'featurs'",
        ValueError,
    ),
}


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("name", list(GRAPH_MISTAKES))
def test_a_wiring_mistake_is_refused_on_each_path_naming_the_node(composed, name, path):
    (nodes, output, extra), message, python_error = GRAPH_MISTAKES[name]
    error = ConfigError if path == "yaml" else python_error
    prefix = "network: " if path == "yaml" else ""
    with pytest.raises(error, match=f"^{prefix}.*{message}") as info:
        build(path, composed, nodes, output, **extra)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", list(GRAPH_MISTAKES))
def test_both_paths_give_the_same_message(composed, name):
    (nodes, output, extra), _, python_error = GRAPH_MISTAKES[name]
    with pytest.raises(ConfigError) as from_yaml:
        build("yaml", composed, copy.deepcopy(nodes), output, **extra)
    with pytest.raises(python_error) as from_python:
        build("python", composed, nodes, output, **extra)
    assert str(from_yaml.value) == f"network: {from_python.value}"


# Non-finite numbers: the YAML path refuses them before anything is built, naming the
# full key (coagents.config.check_finite); the Python path, where they were accepted
# (NaN fails no range comparison), now refuses them when the unit is made or built.
NON_FINITE = {
    "alpha nan": (hyper(alpha=NAN), "agent.module.alpha", r"agent.alpha: values must be finite"),
    "alpha inf": (
        hyper(alpha=float("inf")),
        "agent.module.alpha",
        r"agent.alpha: values must be finite",
    ),
    "init_std nan": (
        hyper(init_std=NAN),
        "agent.module.init_std",
        r"SoftmaxActor: init_std must be a finite number >= 0, got nan",
    ),
    "init_value nan": (
        lambda nodes: nodes["features"]["module"][1].update(init_value=NAN),
        "features.module.init_value",
        r"QLambda: init_value must be a finite number, got nan",
    ),
}


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("name", list(NON_FINITE))
def test_a_non_finite_hyperparameter_is_refused_on_each_path_naming_the_key(composed, name, path):
    edit, key, python_message = NON_FINITE[name]
    nodes, output, extra = mistake(edit)
    if path == "yaml":
        match = rf"^network\.nodes\.{key} must be a finite number, got (nan|inf)$"
    else:
        match = python_message
    with pytest.raises(ConfigError if path == "yaml" else ValueError, match=match):
        build(path, composed, nodes, output, **extra)


def test_a_hyperparameter_distribution_over_non_finite_values_is_refused():
    for bad in (Choice([NAN, 0.1]), Choice([0.1, NAN]), Uniform(0.0, float("inf"))):
        wires = {
            "basis": Wire(BasisNode("fourier"), ["obs"]),
            "agent": Wire(QLambda(1, 3, alpha=bad), ["basis"]),
        }
        with pytest.raises(ValueError, match=r"^agent.alpha: values must be finite numbers"):
            CoagentNetwork(wires, "agent").setup(OBS, ACT)


# -- unused nodes: refused from a config, warned about in Python, kept on request -------
UNUSED_SAID = (
    "node 'extra': no path to the output 'agent' (no node the output depends on reads it, "
    "as an input or as a critic), so it would learn and draw noise without acting; remove it "
    "or wire it in, or set unused='allow' (in a config, unused: allow beside the network's "
    "nodes, e.g. +network.unused=allow) to keep it on purpose (unused nodes: ['extra'])"
)


def test_an_unused_node_is_refused_from_a_config_and_warned_about_in_python(composed):
    """One message: a config's network (a whole run would go by with the slip) refuses
    it, after the key ``network``; a network built in Python warns with the same words
    and is built (code that keeps a node beside the output goes on working)."""
    nodes, output, _ = mistake(extra_critic)
    with pytest.raises(ConfigError) as from_yaml:
        build("yaml", composed, copy.deepcopy(nodes), output)
    assert str(from_yaml.value) == f"network: {UNUSED_SAID}"
    with pytest.warns(UnusedNodeWarning) as caught:
        net = build("python", composed, nodes, output)
    assert [str(w.message) for w in caught if w.category is UnusedNodeWarning] == [UNUSED_SAID]
    assert "extra" in net.nodes and net.unused == "warn"


@pytest.mark.parametrize("path", PATHS)
def test_unused_allow_keeps_an_unused_node_silently_on_either_path(composed, path):
    nodes, output, _ = mistake(extra_critic)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnusedNodeWarning)
        net = build(path, composed, nodes, output, unused="allow")
        assert "extra" in net.nodes and net.unused == "allow"
        assert "extra" in net.trial(0).nodes  # (the trials taken out keep it, quietly)


def test_unused_error_refuses_in_python_and_warn_only_warns_from_a_config(composed):
    nodes, output, _ = mistake(extra_critic)
    with pytest.raises(ValueError) as refused:
        build("python", composed, copy.deepcopy(nodes), output, unused="error")
    assert str(refused.value) == UNUSED_SAID
    with pytest.warns(UnusedNodeWarning, match="node 'extra': no path to the output"):
        net = build("yaml", composed, nodes, output, unused="warn")
    assert "extra" in net.nodes


@pytest.mark.parametrize("path", PATHS)
def test_an_unknown_unused_rule_is_refused(composed, path):
    nodes, output, _ = mistake(extra_critic)
    error = ConfigError if path == "yaml" else ValueError
    said = r"unused must be one of \['warn', 'error', 'allow'\], got 'yes'"
    with pytest.raises(error, match=said):
        build(path, composed, nodes, output, unused="yes")
    with pytest.raises(ValueError, match=said), unused_nodes("yes"):
        pass


def test_train_py_with_unused_warn_says_so_in_train_log(tmp_path):
    """``+network.unused=warn`` keeps the node, and the warning is one ``[train] warning:``
    line of train.log after the key ``network`` (as an action-bounds warning is), not a
    Python warning on stderr that the run's log never sees."""
    run = tmp_path / "run"
    extra = "{module:{_target_:coagents.nodes.BasisNode,kind:identity},inputs:[obs]}"
    result = train(
        f"+network.nodes.extra={extra}", "+network.unused=warn", "logger=quiet",
        "trainer.episodes=1", "trainer.episode_step_cap=20", "trainer.checkpoint_every=0",
        f"hydra.run.dir={run}",
    )  # fmt: skip
    log = (run / "train.log").read_text()
    lines = [line for line in log.splitlines() if "no path to the output" in line]
    assert lines == [
        "[train] warning: network: node 'extra': no path to the output 'action' (no node the "
        "output depends on reads it, as an input or as a critic), so it would learn and draw "
        "noise without acting; remove it or wire it in, or set unused='allow' (in a config, "
        "unused: allow beside the network's nodes, e.g. +network.unused=allow) to keep it on "
        "purpose (unused nodes: ['extra'])"
    ], log
    assert "UnusedNodeWarning" not in result.stderr


def test_the_config_rule_holds_only_inside_its_block():
    wires = lambda: {  # noqa: E731
        "q": Wire(QLambda(1, 2), ["obs"]),
        "spare": Wire(QLambda(1, 2), ["obs"]),
    }
    with unused_nodes("error"), pytest.raises(ValueError, match="node 'spare': no path"):
        CoagentNetwork(wires(), "q")
    with pytest.warns(UnusedNodeWarning):
        CoagentNetwork(wires(), "q")


@pytest.mark.parametrize("path", PATHS)
def test_an_unused_node_of_a_nested_network_is_named(composed, path):
    # the agent's features come from a network of its own, one node of which is spare
    def q(actions):
        return {"_target_": "coagents.units.QLambda", "n_actions": actions}

    inner = {"q": {"module": q(2), "inputs": ["obs"]}, "spare": {"module": q(2), "inputs": ["obs"]}}
    nodes = spec()
    nodes["features"]["module"] = (
        "coagents.network.CoagentNetwork",
        {"output": "q", "nodes": inner},
    )
    said = r"node 'spare': no path to the output 'q'"
    if path == "yaml":  # (the key of the inner network, from Hydra, then the same message)
        with pytest.raises(ConfigError, match=rf"^network\.nodes\.features\.module: {said}"):
            build(path, composed, nodes)
        return
    python_inner = {"q": Wire(QLambda(1, 2), ["obs"]), "spare": Wire(QLambda(1, 2), ["obs"])}
    with pytest.warns(UnusedNodeWarning, match=f"^{said}"):
        CoagentNetwork(python_inner, "q")


# -- mistakes only Python can make (YAML makes a new object per entry, keys are unique) --


def test_one_module_under_two_names_is_refused_naming_both():
    shared = QLambda(1, 3)
    wires = {
        "basis": Wire(BasisNode("fourier"), ["obs"]),
        "a": Wire(shared, ["basis"]),
        "b": Wire(shared, ["basis"]),
        "action": Wire(QLambda(1, 3), ["a", "b"]),
    }
    with pytest.raises(
        ValueError, match="node 'b': its module is the same QLambda object as node 'a'"
    ):
        CoagentNetwork(wires, "action")


def test_names_that_are_one_once_made_strings_are_refused():
    wires = {1: Wire(BasisNode("fourier"), ["obs"]), "1": Wire(QLambda(1, 3), ["obs"])}
    with pytest.raises(ValueError, match=r"node '1': two entries of nodes, 1 and '1', have"):
        CoagentNetwork(wires, "1")


def test_a_mapping_entry_in_python_is_checked_as_its_yaml_twin():
    # a mapping is what Hydra hands the network from YAML; inputs given as one name were
    # split into letters ("unknown input 'f'") where a Wire's were refused
    entry = {"module": QLambda(1, 3), "inputs": "features"}
    with pytest.raises(TypeError, match="node 'agent': inputs must be a list of node names"):
        CoagentNetwork({"features": Wire(QLambda(2, 2), ["obs"]), "agent": entry}, "agent")
    entry = {"module": QLambda(1, 3), "input": ["features"]}
    with pytest.raises(ValueError, match=r"node 'agent': unknown keys \['input'\]"):
        CoagentNetwork({"features": Wire(QLambda(2, 2), ["obs"]), "agent": entry}, "agent")
