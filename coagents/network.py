"""The coagent network: a graph of nodes, evaluated in topological order.

A network is built from a spec that maps node names to a :class:`Wire`:

- ``module``: a :class:`~coagents.node.Node` (a unit population, a structural
  node or another network);
- ``inputs``: the names of the nodes it reads, in order (``"obs"`` is the
  network's own input);
- ``critic``: for units that learn from a broadcast TD error, the name of the
  critic node that supplies it.

In Python::

    net = CoagentNetwork(
        nodes={
            "features": Wire(QLambda(1000, 2), inputs=["obs"]),
            "critic": Wire(TDCritic(), inputs=["features"]),
            "agent": Wire(SoftmaxActor(1, 10), inputs=["features"], critic="critic"),
            ...
        },
        output="agent",
    )
    net.setup(env.observation_space, env.action_space, batch_size=30, seed=0)

(``Wire`` was called ``Node`` before; that name now belongs to the node base
class :class:`coagents.node.Node` alone, and ``from coagents.network import
Node`` raises an error that says so.)

or from YAML through Hydra (``conf/network/*.yaml``), where each ``module`` is
a ``_target_``. Both paths go through the same checks, here, so the same
mistake gets the same error either way, each naming the node. When the
network is made: node names (empty, dotted, ``obs``, two that are one after
``str()``, one module under two names), inputs, critics and the output that
name no node (with the closest name), a critic that is no critic or serves a
node that computes its own signal, a unit without a learning signal, a cycle
(with its path), and a node that nothing the output depends on reads (as an
input or as a critic: it would learn and draw noise without acting; the rule
``unused``: a warning, :class:`UnusedNodeWarning`, for a network built in
Python, an error for one made from a config, silent with ``unused="allow"``).
When it is set up: shapes and action spaces that do not fit, hyperparameters
out of range.

A step (:meth:`act` then :meth:`learn`) follows Algorithm 1: ``act`` samples
every node's output for the new observation; ``learn`` first lets every
critic compute its TD error, then every learning node applies its local
rule to the transition just completed. There is no backpropagation between
nodes: their outputs are sampled tensors and every update is local.
``net(obs)`` is ``net.act(obs)``.

Time limits (:mod:`coagents.learner`): on a step where some replica's
episode was truncated, ``act(obs, final_obs=...)`` first runs a pass at the
final observations (every node's ``act_final``: the TD learners cache their
values there, Sarsa units draw ``a_final``; no other cache changes), then
the usual pass at ``obs``; ``learn(reward, terminated, truncated)`` then
bootstraps the truncated replicas from those values. The final pass draws
its own noise, so only steps with a truncation consume extra draws.

Greedy mode (``net.eval()``): every node acts greedily, no noise is drawn and
no state changes, so ``net.train()`` resumes training exactly; ``learn``
raises. :meth:`CoagentNetwork.select_trials` / :meth:`CoagentNetwork.trial`
take trials out of a batched network as a network of their own.

APCA(k): ``apca={"k": k, "groups": [[agent nodes], [coagent nodes], ...]}``
assigns learning nodes to groups that take turns by
:class:`~coagents.apca.APCASchedule` (Algorithm 1 has two groups: the agent
first, then the coagents). Nodes in no group, and critics always, learn every
step: a critic evaluates the current joint policy, whichever part of it is
changing. When a group's turn begins its eligibility traces are cleared, so
credit never flows across a block in which the group did not learn. ``k > 0``
needs at least two groups (with fewer, nothing would alternate: an error
says so rather than running APCA(0) silently).
"""

from __future__ import annotations

import copy
import difflib
import math
import operator
import warnings
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field

import torch
from gymnasium import spaces

from coagents.apca import APCASchedule
from coagents.learner import check_batch_size
from coagents.node import BuildContext, OutputSpec
from coagents.node import Node as _Node  # (not exported: Node was the old name of Wire)
from coagents.nodes.multiplexer import Multiplexer
from coagents.noise import UniformNoise
from coagents.signal_means import signal_means as means_of
from coagents.spaces import check_action_space, spec_from_space
from coagents.threads import TorchThreads

INPUT = "obs"
#: the eager step on the CPU uses at most one of torch's threads per this many float
#: updates of its weights and traces, and at least one (for less, a thread costs more
#: than it saves, and on a busy machine far more: it spin-waits for cores that other
#: processes hold); the fused step chooses its own threads (docs/native.md)
EAGER_WORK_PER_THREAD = 1_000_000


_Threads = TorchThreads  # (its old name here: networks pickled whole by earlier versions use it)
_ALL_THREADS = TorchThreads(None)  # (networks saved whole before threads were chosen)


@dataclass
class Wire:
    """One entry of a network spec: a node module, the names it reads, its critic."""

    module: _Node
    inputs: list[str] = field(default_factory=list)
    critic: str | None = None


def __getattr__(name: str):
    if name == "Node":  # the old name of Wire: say what it became
        raise ImportError(
            "coagents.network.Node was renamed coagents.network.Wire (one entry of a network "
            "spec: a module, its inputs, its critic); Node now names only the node base class, "
            "coagents.node.Node"
        )
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _as_wire(name: str, entry) -> Wire:
    if isinstance(entry, Wire):
        node = entry
    elif isinstance(entry, _Node):
        node = Wire(entry)
    elif isinstance(entry, Mapping):
        unknown = set(entry) - {"module", "inputs", "critic"}
        if unknown:
            raise ValueError(
                f"node '{name}': unknown keys {sorted(unknown)}; expected module, inputs, critic"
            )
        if "module" not in entry:
            raise ValueError(f"node '{name}': missing 'module'")
        # (inputs as given: a string is refused below, as for a Wire, not split into letters)
        inputs = entry.get("inputs")
        node = Wire(entry["module"], [] if inputs is None else inputs, entry.get("critic"))
    else:
        raise TypeError(
            f"node '{name}': expected a Wire, a node module or a mapping, got {entry!r}"
        )
    if not isinstance(node.module, _Node):
        raise TypeError(
            f"node '{name}': module must be a coagents node (Population, Multiplexer, ...), "
            f"got {type(node.module).__name__}"
        )
    if isinstance(node.inputs, str) or not isinstance(node.inputs, Sequence):
        raise TypeError(
            f"node '{name}': inputs must be a list of node names, got {node.inputs!r} "
            f"(e.g. inputs=[{node.inputs!r}])"
        )
    node.inputs = [str(i) for i in node.inputs]
    if node.critic is not None and not isinstance(node.critic, str):
        raise TypeError(
            f"node '{name}': critic must be the name of one critic node, got {node.critic!r}"
        )
    return node


def _wiring(nodes: Mapping[str, object]) -> dict[str, Wire]:
    """The spec as ``{name: Wire}``, its names checked: each a non-empty string without
    dots, not ``obs``, names distinct after ``str()`` and each module under one name."""
    graph: dict[str, Wire] = {}
    keys: dict[str, object] = {}  # name -> the key it was given as
    owner: dict[int, str] = {}  # id(module) -> the first name it was given
    for key, entry in nodes.items():
        name = str(key)
        if not name or "." in name:
            raise ValueError(
                f"node name {name!r}: a node name must be non-empty and contain no '.' "
                "(torch joins the names of nested modules with dots)"
            )
        if name == INPUT:
            raise ValueError(f"'{INPUT}' names the network input and cannot be a node name")
        if name in keys:
            raise ValueError(
                f"node '{name}': two entries of nodes, {keys[name]!r} and {key!r}, have this "
                "name once made strings; give each node its own name"
            )
        keys[name] = key
        wire = _as_wire(name, entry)
        first = owner.setdefault(id(wire.module), name)
        if first != name:
            raise ValueError(
                f"node '{name}': its module is the same {type(wire.module).__name__} object "
                f"as node '{first}'s; a module is one node with its own weights, so give each "
                "node a module of its own (two modules with the same arguments)"
            )
        graph[name] = wire
    return graph


def _unknown(kind: str, name: str, known, names=None) -> str:
    """``unknown {kind} '{name}'``, with the closest of ``names`` (default: ``known``)."""
    known = list(known)
    close = difflib.get_close_matches(name, known if names is None else list(names), n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return f"unknown {kind} '{name}'{hint} (known: {known})"


class UnusedNodeWarning(UserWarning):
    """A node of a network that nothing the output depends on reads (see ``unused``)."""


#: what a network does with an unused node: warn, refuse, or keep it silently
UNUSED_RULES = ("warn", "error", "allow")
_UNUSED_DEFAULT: ContextVar[str] = ContextVar("coagents_unused_default", default="warn")


@contextmanager
def unused_nodes(rule: str):
    """Within the block, networks given no ``unused`` rule follow ``rule`` (one of
    :data:`UNUSED_RULES`): how a config's network, nested ones too, refuses them
    (:func:`coagents.experiment.build_learner`), where one built in Python warns."""
    if rule not in UNUSED_RULES:
        raise ValueError(f"unused must be one of {list(UNUSED_RULES)}, got {rule!r}")
    token = _UNUSED_DEFAULT.set(rule)
    try:
        yield
    finally:
        _UNUSED_DEFAULT.reset(token)


def _unused(graph: dict[str, Wire], output: str) -> list[str]:
    """The nodes that nothing the output depends on reads, as an input or as a critic."""
    reached, stack = set(), [output]
    while stack:
        name = stack.pop()
        if name in reached or name == INPUT:
            continue
        reached.add(name)
        stack.extend(graph[name].inputs)
        if graph[name].critic is not None:
            stack.append(graph[name].critic)
    return [name for name in graph if name not in reached]


def _topological_order(graph: dict[str, Wire]) -> list[str]:
    """Kahn's algorithm over input edges (and critic edges); raises on a cycle."""
    deps = {name: set(node.inputs) - {INPUT} for name, node in graph.items()}
    for name, node in graph.items():
        if node.critic is not None:
            deps[name].add(node.critic)
    order, ready = [], [name for name in graph if not deps[name]]
    while ready:
        name = ready.pop(0)
        order.append(name)
        for other in graph:
            if name in deps[other]:
                deps[other].discard(name)
                if not deps[other]:
                    ready.append(other)
    if len(order) < len(graph):
        stuck = sorted(set(graph) - set(order))
        served = _critic_downstream(graph, stuck)
        if served is not None:  # (the inputs alone have no cycle: a critic edge closes it)
            name, path = served
            critic = graph[name].critic
            raise ValueError(
                f"node '{name}' learns from critic '{critic}', but '{critic}' reads its output "
                f"({' -> '.join(path)}), so the inputs have no cycle but the critic edge closes "
                f"one: a critic is ordered before the nodes it serves, and one whose state "
                f"holds an actor's own action values that action, not the state, so its TD "
                f"error is no advantage for the actor; wire '{critic}' to nodes upstream of "
                f"'{name}', or give '{name}' a critic of its own"
            )
        raise ValueError(f"the network has a cycle through nodes {stuck}: {_cycle(deps, stuck)}")
    return order


def _cycle(deps: dict[str, set[str]], stuck: list[str]) -> str:
    """One cycle among ``stuck`` (whose remaining ``deps`` are stuck nodes too), in words."""
    path, node = [], stuck[0]
    while node not in path:  # (every stuck node still waits on a stuck node)
        path.append(node)
        node = min(deps[node])
    cycle = path[path.index(node) :][::-1]  # from reader -> source to source -> reader
    if len(cycle) == 1:
        return f"node '{node}' reads its own output (a node cannot be its own input or critic)"
    return (
        f"{' -> '.join([*cycle, cycle[0]])} (each reads the one before it, as an input or as "
        "its critic; a network is evaluated in order, so no node may read its own output)"
    )


def _critic_downstream(graph: dict[str, Wire], stuck: list[str]):
    """``(actor, path from it to its critic)`` if the input edges alone have no cycle and
    some actor's critic reads the actor's output (through ``path``); else ``None``."""
    readers: dict[str, list[str]] = {name: [] for name in graph}
    for name, node in graph.items():
        for source in node.inputs:
            if source != INPUT:
                readers[source].append(name)
    state: dict[str, int] = {}  # a depth-first search for a cycle of input edges

    def cyclic(name: str) -> bool:
        state[name] = 1
        for reader in readers[name]:
            if state.get(reader) == 1 or (reader not in state and cyclic(reader)):
                return True
        state[name] = 2
        return False

    if any(name not in state and cyclic(name) for name in graph):
        return None
    for name in stuck:
        critic = graph[name].critic
        if critic is None:
            continue
        parents, frontier = {name: None}, [name]  # breadth first, from the actor
        while frontier and critic not in parents:
            nxt = []
            for node in frontier:
                for reader in readers[node]:
                    if reader not in parents:
                        parents[reader] = node
                        nxt.append(reader)
            frontier = nxt
        if critic in parents:
            path, node = [], critic
            while node is not None:
                path.append(node)
                node = parents[node]
            return name, path[::-1]
    return None


class CoagentNetwork(_Node):
    """A coagent network; a learner, and itself a node of bigger networks.

    Args:
        nodes: ``{name: Wire | mapping(module=, inputs=, critic=) | module}``.
        output: the node whose output is the network's action.
        apca: ``{"k": int, "groups": [[names], ...]}`` (``k > 0`` needs two
            groups or more), or ``APCASchedule(k=0)``; default: APCA(0).
        unused: what to do with nodes that nothing the output depends on
            reads (as an input or as a critic), which learn and draw noise
            every step without acting: ``"warn"`` (an
            :class:`UnusedNodeWarning` naming them), ``"error"`` (a
            ``ValueError`` naming the first) or ``"allow"`` (kept silently: an
            ablation that disconnects a node on purpose); ``None``: ``"warn"``,
            or ``"error"`` for a network made from a config (``train.py``; say
            ``unused: allow`` there to keep one).
        observation_space, action_space, batch_size, seed, device, dtype: if
            ``observation_space`` is given the network is set up at once
            (see :meth:`setup`).
    """

    learns = True
    stochastic = True

    def __init__(
        self,
        nodes: Mapping[str, object],
        output: str,
        *,
        apca: Mapping | APCASchedule | None = None,
        unused: str | None = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        batch_size: int = 1,
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if not isinstance(nodes, Mapping) or not nodes:
            raise ValueError("a CoagentNetwork needs a non-empty mapping of nodes")
        rule = _UNUSED_DEFAULT.get() if unused is None else unused
        if rule not in UNUSED_RULES:
            raise ValueError(f"unused must be one of {list(UNUSED_RULES)}, got {unused!r}")
        graph = _wiring(nodes)
        self._check_names(graph, output)
        self._check_learning_signals(graph)
        self._check_credit_gates(graph)
        self.order = _topological_order(graph)
        spare = _unused(graph, output)
        if spare and rule != "allow":
            message = (
                f"node '{spare[0]}': no path to the output '{output}' (no node the output "
                "depends on reads it, as an input or as a critic), so it would learn and draw "
                "noise without acting; remove it or wire it in, or set unused='allow' (in a "
                "config, unused: allow beside the network's nodes, e.g. +network.unused=allow) "
                f"to keep it on purpose (unused nodes: {spare})"
            )
            if rule == "error":
                raise ValueError(message)
            warnings.warn(message, UnusedNodeWarning, stacklevel=2)
        self.unused = rule
        self.graph = graph
        self.output_name = output
        self.nodes = torch.nn.ModuleDict({name: graph[name].module for name in self.order})
        self.schedule, self.groups = self._parse_apca(apca, graph)
        self.critics = [n for n in self.order if graph[n].module.is_critic]
        self.noise: UniformNoise | None = None  # run-time draws, from setup()
        self._acts = 0  # act() calls since setup; learn() needs two (one transition)
        self.multiplexers = [n for n in self.order if isinstance(graph[n].module, Multiplexer)]
        self._group_was_learning = [True] * len(self.groups)
        self._final_pass = False  # act() ran a pass at final observations for the next learn()
        self.device, self.dtype = torch.device(device), dtype  # (where setup() builds it)
        if observation_space is not None:
            self.setup(
                observation_space,
                action_space,
                batch_size=batch_size,
                seed=seed,
                device=device,
                dtype=dtype,
            )

    # -- validation -------------------------------------------------------------------
    @staticmethod
    def _check_names(graph: dict[str, Wire], output) -> None:
        """Every input, critic and the output names a node (inputs: or ``obs``)."""
        for name, node in graph.items():
            for source in node.inputs:
                if source != INPUT and source not in graph:
                    known = [INPUT, *sorted(graph)]
                    raise ValueError(f"node '{name}': {_unknown('input', source, known)}")
            if node.critic is not None and node.critic not in graph:
                critics = sorted(n for n, w in graph.items() if w.module.is_critic)
                unknown = _unknown("critic", node.critic, critics, graph)
                raise ValueError(f"node '{name}': {unknown}")
        if not isinstance(output, str) or output not in graph:
            close = difflib.get_close_matches(str(output), list(graph), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ValueError(f"output '{output}' is not a node (nodes: {sorted(graph)}){hint}")

    @staticmethod
    def _check_learning_signals(graph: dict[str, Wire]) -> None:
        for name, node in graph.items():
            module = node.module
            if node.critic is None:
                if module.needs_td_error:
                    raise ValueError(
                        f"node '{name}' ({type(module).__name__}) learns from a broadcast TD "
                        "error but is wired to no critic; set critic=<name of a critic node>"
                    )
                continue
            if not graph[node.critic].module.is_critic:
                raise ValueError(
                    f"node '{name}': critic '{node.critic}' is a "
                    f"{type(graph[node.critic].module).__name__}, not a critic"
                )
            if not module.needs_td_error:
                raise ValueError(
                    f"node '{name}' ({type(module).__name__}) computes its own learning signal; "
                    f"it cannot take a TD error from critic '{node.critic}'"
                )

    @staticmethod
    def _check_credit_gates(graph: dict[str, Wire]) -> None:
        """A nested network takes no credit gates (its units are its own nodes'), so a
        gating multiplexer over one would let its unselected units learn, silently."""
        for name, node in graph.items():
            module = node.module
            if not isinstance(module, Multiplexer) or not module.gate_credit:
                continue
            for source in node.inputs[1:]:
                if source in graph and isinstance(graph[source].module, CoagentNetwork):
                    raise ValueError(
                        f"node '{name}' (Multiplexer, gate_credit=True): its source '{source}' "
                        "is a nested CoagentNetwork, which cannot tell which of its units were "
                        "selected, so its unselected units would learn from every step; set "
                        "gate_credit=False (every unit then learns from every step, openly), "
                        f"or wire the units of '{source}' into this network"
                    )

    @staticmethod
    def _parse_apca(apca, graph: dict[str, Wire]) -> tuple[APCASchedule, list[list[str]]]:
        learners = sorted(
            name for name, node in graph.items() if node.module.learns and not node.module.is_critic
        )
        example = (
            f"e.g. apca={{'k': K, 'groups': [[agent nodes], [coagent nodes]]}} from {learners}"
        )
        if apca is None:
            return APCASchedule(k=0, n_groups=1), []
        if isinstance(apca, APCASchedule):
            if apca.k:
                raise ValueError(
                    f"apca: APCASchedule(k={apca.k}) says how long each turn lasts but not whose "
                    f"turns they are; pass the groups of nodes that alternate, {example} "
                    "(Algorithm 1: the agent, then the coagents), or use k=0"
                )
            return apca, []
        if not isinstance(apca, Mapping):
            raise TypeError(f"apca: expected a mapping with k and groups, got {apca!r}")
        unknown = set(apca) - {"k", "groups"}
        if unknown:
            raise ValueError(f"apca: unknown keys {sorted(unknown)}; expected k, groups")
        raw_groups = apca.get("groups") or []
        if isinstance(raw_groups, str) or not isinstance(raw_groups, Sequence):
            raise TypeError(
                f"apca.groups must be a list of lists of node names, got {raw_groups!r}"
            )
        for index, group in enumerate(raw_groups):
            if isinstance(group, str) or not isinstance(group, Sequence):
                raise TypeError(
                    f"apca.groups[{index}] must be a list of node names, got {group!r} (each "
                    f"group is a list: groups=[['agent'], ['features', 'primitives']])"
                )
        groups = [list(g) for g in raw_groups]
        seen: dict[str, int] = {}
        for index, group in enumerate(groups):
            if not group:
                raise ValueError(f"apca.groups[{index}] is empty; every group needs a node")
            for name in group:
                if name not in graph:
                    raise ValueError(f"apca.groups[{index}]: unknown node '{name}'")
                if name in seen:
                    raise ValueError(
                        f"apca.groups: node '{name}' is in groups {seen[name]} and {index}"
                    )
                module = graph[name].module
                if module.is_critic:
                    raise ValueError(
                        f"apca.groups[{index}]: '{name}' is a critic; critics learn every step"
                    )
                if not module.learns:
                    raise ValueError(f"apca.groups[{index}]: node '{name}' does not learn")
                seen[name] = index
        k = apca.get("k", 0)
        try:  # (an integer of any kind, numpy's included; not 2.5, "3" or True)
            k = operator.index(k) if not isinstance(k, bool) else None
        except TypeError:
            k = None
        if k is None:
            raise ValueError(f"apca: k must be an integer >= 0, got {apca.get('k')!r}")
        schedule = APCASchedule(k=k, n_groups=max(len(groups), 1))
        if schedule.k and len(groups) < 2:
            given = "no groups" if not groups else f"one group, {groups[0]}"
            raise ValueError(
                f"apca: k={schedule.k} makes groups of nodes take turns, but apca has {given}, "
                f"so nothing would alternate (APCA(0) in effect); give two groups or more, "
                f"{example.replace('K', str(schedule.k))}, or set k=0"
            )
        return schedule, groups

    # -- building ---------------------------------------------------------------------
    def setup(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space | None = None,
        *,
        batch_size: int = 1,
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> CoagentNetwork:
        """Build every node for ``batch_size`` replicas reading ``observation_space``.

        Build-time draws (initial weights, per-unit hyperparameters) come from a
        CPU generator seeded with ``seed``; run-time draws from a
        :class:`~coagents.noise.UniformNoise` seeded with ``seed + 1``. Checks the output against
        ``action_space`` when given.
        """
        check_batch_size(batch_size)
        device = torch.device(device)
        # what select_trials() needs to build the same network for other trials
        self.__dict__["_setup"] = dict(
            observation_space=observation_space, action_space=action_space, seed=int(seed)
        )
        build_generator = torch.Generator().manual_seed(int(seed))
        noise = UniformNoise(int(seed) + 1, device, dtype)
        ctx = BuildContext(batch_size, device, dtype, build_generator, "network", noise)
        self.build([spec_from_space(observation_space)], ctx)
        if action_space is not None:
            check_action_space(self.output, action_space, f"network output '{self.output_name}'")
        return self

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        if len(inputs) != 1:
            raise ValueError(f"node '{ctx.name}' (CoagentNetwork) takes exactly one input")
        if self.output is None:
            # the unbuilt nodes, kept (not as submodules) to build copies for other trials
            self.__dict__["_template"] = copy.deepcopy(dict(self.nodes.items()))
        self._begin_build(ctx)
        self.noise = ctx.noise
        self.device, self.dtype = ctx.device, ctx.dtype
        specs: dict[str, OutputSpec] = {INPUT: inputs[0]}
        prefix = "" if ctx.name == "network" else f"{ctx.name}."
        for name in self.order:
            node = self.graph[name]
            child = BuildContext(
                ctx.batch_size,
                ctx.device,
                ctx.dtype,
                ctx.generator,
                prefix + name,
                ctx.noise,
            )
            specs[name] = node.module.build([specs[i] for i in node.inputs], child)
        self.specs = specs
        self.output = specs[self.output_name]
        # the nodes whose act draws noise here (nested networks draw their own)
        self._sampled = [
            name
            for name in self.order
            if self.graph[name].module.stochastic
            and not isinstance(self.graph[name].module, CoagentNetwork)
        ]
        self._sampled_modules = [self.graph[name].module for name in self._sampled]
        # the per-step loops, resolved once: (name, module, input names [, critic])
        self._acting = [(n, self.graph[n].module, tuple(self.graph[n].inputs)) for n in self.order]
        self._learning = [
            (n, self.graph[n].module, self.graph[n].critic)
            for n in self.order
            if self.graph[n].module.learns and not self.graph[n].module.is_critic
        ]
        self._gated = []  # (multiplexer, its learning sources, their specs)
        for name in self.multiplexers:
            sources = self.graph[name].inputs[1:]
            self._gated.append((self.graph[name].module, sources, [specs[s] for s in sources]))
        self._bind_plan()  # (kernel='native' on a node that cannot be fused fails here)
        # the eager step's threads, from its work (the nodes' weights and traces)
        work = sum(
            t.numel()
            for m in self.nodes.values()
            for k, t in [*m.named_parameters(recurse=False), *m.named_buffers(recurse=False)]
            if t is not None and (k == "weight" or k.startswith("trace"))
        )
        limit = max(1, 2 * work // EAGER_WORK_PER_THREAD)  # (updated and read: twice)
        self._threads = TorchThreads(limit if ctx.device.type == "cpu" else None)
        return self.output

    # -- fused execution (coagents.native) ----------------------------------------------
    def _bind_plan(self):
        """The fused plan of this network's step, bound now (``None``: all eager)."""
        from coagents.native.fused import Plan

        plan = Plan.for_network(self)
        self.__dict__["_plan"] = plan
        return plan

    def _fused(self):
        """The plan to run this step on, rebound if a node's tensors moved (``None``: eager)."""
        state = self.__dict__
        # (no plan yet: after a move, a copy or unpickling)
        plan = state["_plan"] if "_plan" in state else self._bind_plan()
        if plan is None or not plan.nodes_training():
            return None  # a node in greedy mode (its own eval()): the eager code, as without C
        if not plan.valid():
            return self._bind_plan()
        return plan

    def kernels(self) -> dict[str, str]:
        """How each node runs: ``{name: "native" | "eager"}`` (see :mod:`coagents.native`)."""
        if self.output is None:
            raise RuntimeError("the network is not set up; call setup(...) first")
        plan = self._fused()
        return plan.describe() if plan is not None else dict.fromkeys(self.order, "eager")

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_plan", None)  # ctypes structs: bound again where it is loaded
        return state

    # -- the learner protocol ---------------------------------------------------------
    def act(
        self,
        obs: torch.Tensor,
        *,
        final_obs: torch.Tensor | None = None,
        noise: Mapping[str, torch.Tensor] | None = None,
        final_noise: Mapping[str, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Sample every node for observation ``obs`` ``[B, ...]``; returns the output node's.

        Args:
            obs: the observations (for replicas whose episode just ended, the
                first observation of the next episode).
            final_obs: ``[B, ...]``, on steps where some replica was truncated:
                the last observation of each ended episode (rows of the other
                replicas are ignored; Gymnasium's ``info["final_obs"]``). A
                pass at these comes first, for the next :meth:`learn`'s bootstrap.
            noise, final_noise: optionally the uniform draws of stochastic
                nodes by name (shapes from each node's ``noise_shape()``), for
                the pass at ``obs`` and at ``final_obs``; reproducible tests.

        In greedy mode (``eval()``) ``final_obs`` and ``noise`` are unused.
        """
        if self.output is None:
            raise RuntimeError("the network is not set up; call setup(...) first")
        if not self.training:
            return self._act_greedy(obs)
        if noise is not None:
            noise = self._given_draws(noise, "noise")
        self._act_prelude(obs, final_obs, final_noise)
        plan = self._fused()
        if plan is not None:
            return plan.act(obs, noise)  # (the plan checks obs as C reads it)
        obs = self._checked_obs(obs, "obs")
        with torch.no_grad(), self.__dict__.get("_threads", _ALL_THREADS):
            values: dict[str, torch.Tensor] = {INPUT: obs}
            draws = self._draws(noise)
            for name, module, inputs in self._acting:
                values[name] = module.act(*[values[i] for i in inputs], noise=draws.get(name))
            return values[self.output_name]

    def _checked_obs(self, obs, what: str) -> torch.Tensor:
        """``obs`` as a tensor of ``[B, *spec]`` (any shape with one replica's worth per row),
        or a ``ValueError`` naming ``what``: a wrong width would otherwise be written into
        the units' input vectors (over the bias, or leaving the last step's entries)."""
        if not isinstance(obs, torch.Tensor):
            obs = torch.as_tensor(obs, device=self.device)
        spec, B = self.specs[INPUT], self.batch_size
        if obs.dim() == 0 or obs.shape[0] != B or obs[0].numel() != spec.numel:
            raise ValueError(
                f"{what} must be [{B}, {', '.join(map(str, spec.shape))}] (batch size, then "
                f"one observation of {spec.describe()}), got {tuple(obs.shape)}"
            )
        return obs

    def _given_draws(self, noise: Mapping, what: str) -> dict[str, torch.Tensor]:
        """Draws given by node name, each reshaped to the node's ``noise_shape()``; a name
        that draws nothing here, or a draw of another size, is a ``ValueError``."""
        if not isinstance(noise, Mapping):
            raise TypeError(f"{what} must map node names to draws, got {type(noise).__name__}")
        shapes = {
            n: m.noise_shape() for n, m in zip(self._sampled, self._sampled_modules, strict=True)
        }
        unknown = sorted(set(noise) - set(shapes))
        if unknown:
            raise ValueError(
                f"{what}: {unknown} draw nothing in this network; the nodes that draw are "
                f"{sorted(shapes)}"
            )
        given = {}
        for name, value in noise.items():
            if value is None:
                continue
            value = torch.as_tensor(value, device=self.device, dtype=self.dtype)
            shape = tuple(shapes[name])
            if value.numel() != math.prod(shape):
                raise ValueError(
                    f"{what}['{name}'] must hold {math.prod(shape)} draws (noise_shape() "
                    f"{shape}), got a tensor of shape {tuple(value.shape)}"
                )
            given[name] = value.reshape(shape)
        return given

    def _draws(self, noise: Mapping[str, torch.Tensor] | None) -> dict[str, torch.Tensor]:
        """This pass's uniform draws by node: ``noise``'s, the rest from the stream."""
        shapes = [module.noise_shape() for module in self._sampled_modules]
        if noise is None:
            return dict(zip(self._sampled, self.noise.draw(shapes), strict=True))
        missing = [i for i, name in enumerate(self._sampled) if noise.get(name) is None]
        drawn = self.noise.draw([shapes[i] for i in missing])
        draws = {self._sampled[i]: d for i, d in zip(missing, drawn, strict=True)}
        draws.update({k: v for k, v in noise.items() if v is not None})
        return draws

    def _act_final(self, final_obs: torch.Tensor, noise) -> torch.Tensor:
        """Every node's ``act_final`` at the final observations (caches only bootstrap values)."""
        values: dict[str, torch.Tensor] = {INPUT: final_obs}
        draws = self._draws(noise)
        for name, module, inputs in self._acting:
            values[name] = module.act_final(*[values[i] for i in inputs], noise=draws.get(name))
        self.__dict__["_final_pass"] = True
        return values[self.output_name]

    @torch.no_grad()
    def act_final(self, obs: torch.Tensor, noise=None) -> torch.Tensor:
        """As a node of a bigger network: the pass at the final observations."""
        if not self.training:
            return self._act_greedy(obs)
        return self._act_final(obs, None)

    @torch.no_grad()
    def _act_greedy(self, obs: torch.Tensor) -> torch.Tensor:
        """Greedy mode: every node's greedy ``act``; no draws, no state changed."""
        values: dict[str, torch.Tensor] = {INPUT: self._checked_obs(obs, "obs")}
        for name, module, inputs in self._acting:
            values[name] = module.act(*[values[i] for i in inputs])
        return values[self.output_name]

    def _credit_gates(self) -> dict[str, torch.Tensor]:
        """Which units of each multiplexed source were selected at the previous step."""
        gates: dict[str, torch.Tensor] = {}
        for multiplexer, sources, specs in self._gated:
            masks = multiplexer.source_masks(specs)
            for source, mask in zip(sources, masks or (), strict=False):
                if source != INPUT and self.graph[source].module.learns:
                    gates[source] = mask
        return gates

    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None,
        *,
        td_error: torch.Tensor | None = None,
        active: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Apply every local rule to the last transition; returns the TD errors by node.

        Args:
            reward: ``[B]`` float.
            terminated: ``[B]`` bool: terminal states (no bootstrap).
            truncated: ``[B]`` bool: episodes cut by a time limit (bootstrap
                from the values of the pass at ``final_obs`` that the latest
                :meth:`act` ran); ``None`` when there are none.
            mask: ``[B]`` bool, replicas that learn (``None``: all).
        """
        plan = self._fused()
        if plan is None:  # (the plan checks its arguments as C reads them)
            reward, terminated, truncated, mask = self._checked_learn_args(
                reward, terminated, truncated, mask
            )
        truncated, paused, final_pass = self._learn_prelude(truncated)
        if plan is not None:
            signals = plan.learn(reward, terminated, truncated, mask, paused, final_pass)
            self.schedule.advance()
            self.__dict__["_learned_at"] = self._acts
            return signals
        with torch.no_grad(), self.__dict__.get("_threads", _ALL_THREADS):
            gates = self._credit_gates()
            signals: dict[str, torch.Tensor] = {}
            for name in self.critics:
                module = self.graph[name].module
                signals[name] = module.learn(reward, terminated, truncated, mask=mask)
            for name, module, critic in self._learning:
                if name in paused:
                    continue
                out = module.learn(
                    reward,
                    terminated,
                    truncated,
                    td_error=signals[critic] if critic is not None else None,
                    active=gates.get(name),
                    mask=mask,
                )
                if isinstance(out, torch.Tensor):
                    signals[name] = out
                elif isinstance(out, Mapping):
                    signals.update({f"{name}.{k}": v for k, v in out.items()})
        self.schedule.advance()
        self.__dict__["_learned_at"] = self._acts
        return signals

    def _checked_learn_args(self, reward, terminated, truncated, mask) -> tuple:
        """learn's ``[B]`` arguments as tensors (reward in the network's dtype, flags bool:
        nonzero is set), or an error naming the argument (the eager rules would broadcast
        a wrong size, or fail inside torch)."""
        B, out = self.batch_size, []
        for name, value, dtype in (
            ("reward", reward, self.dtype),
            ("terminated", terminated, torch.bool),
            ("truncated", truncated, torch.bool),
            ("mask", mask, torch.bool),
        ):
            if value is None and name in ("truncated", "mask"):
                out.append(None)
                continue
            try:
                value = torch.as_tensor(value, device=self.device)
            except (TypeError, ValueError, RuntimeError) as error:
                raise TypeError(
                    f"learn(): {name} must be a tensor of shape ({B},): {error}"
                ) from None
            if value.numel() != B or (value.dim() and value.shape[0] != B):
                raise ValueError(
                    f"learn(): {name} must have shape ({B},), got {tuple(value.shape)}"
                )
            value = value.reshape(B)
            if dtype is torch.bool:
                out.append(value if value.dtype is torch.bool else value != 0)
            else:
                out.append(value.to(dtype))
        return tuple(out)

    def act_learn(
        self,
        obs: torch.Tensor,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None,
        *,
        mask: torch.Tensor | None = None,
        final_obs: torch.Tensor | None = None,
        noise: Mapping[str, torch.Tensor] | None = None,
        final_noise: Mapping[str, torch.Tensor] | None = None,
        signal_means: bool = False,
        copy_signals: bool = True,
    ) -> tuple:
        """``act(obs, final_obs=...)`` then ``learn(reward, terminated, truncated, mask=...)``.

        One step of Algorithm 1 after the environment's (lines 10-17): returns
        ``(action, signals)``, exactly what the two calls return one after the
        other. Where every node is fused, each trial goes through both in one
        call into C (a trial's act and learn touch only its own tensors, so the
        order of the work across trials does not matter), and the weights and
        traces stream from memory once per step instead of twice: the act's
        read of them leaves them in cache for the learn (docs/native.md).

        With ``signal_means=True`` it returns ``(action, signals, means)``:
        ``means`` float64 ``[len(signals), B]``, row ``i`` each trial's mean
        ``|delta|`` of the ``i``-th signal (:mod:`coagents.signal_means`; the
        trainer's ``td_abs``). A fused step makes them in C as it copies the
        signals out, which spares the caller a second pass over them. With
        ``copy_signals=False`` the signals' names (a tuple, in the table's row
        order) come in place of the signals: a fused step then copies none of
        them out (the trainer, which needs only the table, steps so).
        """
        plan = self._fused() if self.training and self.output is not None else None
        # learn's check of a truncation without a final pass, made here once: where it
        # fails, the two calls, so that learn raises its error after the act, as they would
        checked = truncated is not None and not self.__dict__["_final_pass"]
        if (
            plan is None
            or plan.both is None
            or self._acts < 1
            or (checked and plan.any_set(truncated))
        ):
            draws = {} if noise is None and final_noise is None else dict(noise=noise)
            if final_noise is not None:
                draws["final_noise"] = final_noise
            action = self.act(obs, final_obs=final_obs, **draws)
            signals = self.learn(reward, terminated, truncated, mask=mask)
            means = means_of(signals, self.batch_size) if signal_means else None
            if not copy_signals:
                signals = tuple(signals)
            return (action, signals, means) if signal_means else (action, signals)
        if noise is not None:
            noise = self._given_draws(noise, "noise")
        self._act_prelude(obs, final_obs, final_noise)
        truncated, paused, final_pass = self._learn_prelude(truncated, checked=checked)
        if final_obs is not None:  # (the final pass ran torch code on the nodes: checked again)
            plan = self._fused()
        action, signals, means = plan.act_learn(
            obs, noise, reward, terminated, truncated, mask, paused, final_pass, signal_means,
            copy_signals,
        )  # fmt: skip
        self.schedule.advance()
        self.__dict__["_learned_at"] = self._acts
        return (action, signals, means) if signal_means else (action, signals)

    def _act_prelude(self, obs, final_obs, final_noise) -> None:
        """act's part before the nodes act: the pass at final observations, the count."""
        if final_obs is not None:  # a truncation: the final observations' pass first
            if final_obs.shape != obs.shape:
                raise ValueError(
                    f"final_obs must have the shape of obs {tuple(obs.shape)}, "
                    f"got {tuple(final_obs.shape)}"
                )
            final_obs = self._checked_obs(final_obs, "final_obs")
            if final_noise is not None:
                final_noise = self._given_draws(final_noise, "final_noise")
            with torch.no_grad():
                self._act_final(final_obs, final_noise)
        self.__dict__["_acts"] += 1  # (past nn.Module.__setattr__: this is the hot path)

    def _learn_prelude(self, truncated, checked: bool = False):
        """learn's checks and APCA bookkeeping: ``(truncated or None, paused, final pass)``
        (``checked``: the caller has found no replica truncated)."""
        if not self.training:
            raise RuntimeError(
                "the network is in greedy (eval) mode, where it does not learn; call "
                "net.train() before net.learn()"
            )
        if self._acts < 2:
            raise RuntimeError(
                "learn() needs a transition: call act() on the first observation and again on "
                "the next one before learning (Algorithm 1 samples a' before the update)"
            )
        state = self.__dict__
        if state.get("_learned_at") == state["_acts"]:
            raise RuntimeError(
                "learn() has already applied the transition that ends at the latest act(); "
                "call act() on the next observation before learning again"
            )
        final_pass = state["_final_pass"]
        if final_pass:
            state["_final_pass"] = False
        elif truncated is not None:
            if not checked and bool(truncated.any()):
                rows = truncated.nonzero().flatten().tolist()
                raise RuntimeError(
                    f"learn(): replicas {rows} were truncated, but the latest act() got no "
                    "final_obs to bootstrap from; call act(obs, final_obs=info['final_obs']) on "
                    "steps where any replica is truncated"
                )
            truncated = None  # (the units' cheap path: nothing truncated)
        paused = set()
        if self.schedule.k:  # APCA(k >= 1): groups take turns
            learning = self.schedule.mask()
            for index, group in enumerate(self.groups):
                if learning[index] and not self._group_was_learning[index]:
                    everyone = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
                    for name in group:
                        self.graph[name].module.reset(everyone)
                self._group_was_learning[index] = learning[index]
                if not learning[index]:
                    paused.update(group)
        return truncated, paused, final_pass

    def reset(self, mask: torch.Tensor) -> None:
        for module in self.nodes.values():
            module.reset(mask)

    # -- taking trials out ------------------------------------------------------------
    def trial(self, index: int) -> CoagentNetwork:
        """Trial ``index`` as a one-trial network (see :meth:`select_trials`)."""
        return self.select_trials([index])

    def select_trials(self, trials: Sequence[int], *, seed: int | None = None) -> CoagentNetwork:
        """The replicas ``trials`` of this network as a new, set-up network of their own.

        The new network has ``batch_size=len(trials)``, the same nodes and
        wiring, device, dtype and kernels (native or eager), and the selected
        replicas' state: weights, traces, per-unit hyperparameters, caches and
        the APCA schedule's position. In greedy mode it therefore acts exactly
        as those trials do inside this network, and its ``state_dict()`` loads
        (``torch.load(..., weights_only=True)``) into any network built from
        the same config with that batch size. Its run-time draws come from a
        fresh stream seeded by ``seed`` (default: this network's seed), as the
        batched network's stream is shared by all its trials and cannot be split.
        It starts in the mode (train or eval) this network is in.
        """
        if self.output is None:
            raise RuntimeError("the network is not set up; call setup(...) first")
        setup = self.__dict__.get("_setup")
        if setup is None:
            raise RuntimeError(
                "select_trials() works on a network set up by setup(); this one is a node of a "
                "bigger network (select the trials of that one)"
            )
        B = self.batch_size
        if isinstance(trials, int) or not isinstance(trials, Sequence) or not trials:
            raise ValueError(f"trials must be a non-empty list of trial indices, got {trials!r}")
        index = []
        for trial in trials:
            if isinstance(trial, bool) or not isinstance(trial, int) or not 0 <= trial < B:
                raise ValueError(f"trials: {trial!r} is not a trial index in [0, {B})")
            index.append(trial)
        seed = setup["seed"] if seed is None else int(seed)
        selected = self._rebuilt(len(index), seed)
        source, target = self.state_dict(), selected.state_dict()
        batched = self._batched_keys(source, target, len(index), seed)
        rows = torch.tensor(index, dtype=torch.long, device=self.device)
        state = {}
        for key, value in target.items():
            old = source[key]
            if key.endswith("_extra_state"):  # the network's bookkeeping; its own noise stream
                state[key] = {**old, **({"noise": value["noise"]} if "noise" in value else {})}
            elif key in batched:
                state[key] = old.index_select(0, rows.to(old.device))
            else:
                state[key] = old.clone()
        selected.load_state_dict(state)
        return selected.train(self.training)

    def _rebuilt(self, batch_size: int, seed: int) -> CoagentNetwork:
        """A fresh network of the same nodes, set up for ``batch_size`` replicas."""
        template = self.__dict__.get("_template")
        if template is None:  # (a network saved whole by a version without templates)
            raise RuntimeError(
                "select_trials() needs the network's unbuilt nodes, which this network (loaded "
                "from an older save) lacks; build it anew from its config and load its state_dict"
            )
        nodes = {
            name: Wire(copy.deepcopy(template[name]), list(wire.inputs), wire.critic)
            for name, wire in self.graph.items()
        }
        apca = {"k": self.schedule.k, "groups": [list(g) for g in self.groups]}
        network = CoagentNetwork(
            nodes,
            self.output_name,
            apca=apca if self.groups else None,
            unused="allow",  # (this graph was accepted, or warned about, once already)
        )
        setup = self.__dict__["_setup"]
        return network.setup(
            setup["observation_space"],
            setup["action_space"],
            batch_size=batch_size,
            seed=seed,
            device=self.device,
            dtype=self.dtype,
        )

    def _batched_keys(self, source: dict, target: dict, k: int, seed: int) -> set[str]:
        """The state keys with a leading replica axis (the others, e.g. a basis's, are shared)."""
        if self.batch_size == k:  # the same shapes either way: ask a network of k + 1
            probe = self._rebuilt(k + 1, seed).state_dict()
            return {
                key for key, value in probe.items()
                if isinstance(value, torch.Tensor) and value.shape != target[key].shape
            }  # fmt: skip
        batched = set()
        for key, value in target.items():
            old = source[key]
            if not isinstance(value, torch.Tensor) or value.shape == old.shape:
                continue
            if value.shape[1:] != old.shape[1:] or value.shape[0] != k:
                raise RuntimeError(f"select_trials: cannot tell how to slice '{key}'")
            batched.add(key)
        return batched

    # -- state --------------------------------------------------------------------------
    def state_dict(self, *args, **kwargs):
        if self.output is None:
            raise RuntimeError(
                "CoagentNetwork.state_dict(): the network is not set up, so it holds no state "
                "yet; call setup(observation_space, action_space, batch_size=...) first"
            )
        return super().state_dict(*args, **kwargs)

    def load_state_dict(self, state_dict, *args, **kwargs):
        if self.output is None:
            raise RuntimeError(
                "CoagentNetwork.load_state_dict(): set the network up first (setup(...) with "
                "the batch size the state was saved with), then load"
            )
        return super().load_state_dict(state_dict, *args, **kwargs)

    def _apply(self, fn, recurse=True):
        # .to()/.double()/.cuda(): device and dtype follow the tensors, and so do the draws
        if self.noise is not None and self.node_name == "network":
            try:  # (where a tensor would go, asked before any moves: not half-way through)
                target = fn(torch.zeros(1, device=self.device, dtype=self.dtype)).device
            except Exception:  # noqa: BLE001  (not a move: let torch say what it says)
                target = None
            if target is not None and target.type == "meta":
                raise ValueError(
                    "a CoagentNetwork cannot move to the meta device: its run-time draws need "
                    "a random generator there, which meta has none of (nothing was moved)"
                )
        out = super()._apply(fn, recurse)
        self.__dict__.pop("_plan", None)  # the tensors moved: bound again at the next act
        tensors = [*self.parameters(), *self.buffers()]
        floating = next((t for t in tensors if t.is_floating_point()), None)
        if floating is not None:
            self.device, self.dtype = floating.device, floating.dtype
            if self.noise is not None and self.node_name == "network":
                self.noise.to(self.device, self.dtype)
        return out

    def get_extra_state(self) -> dict:
        state = {
            "apca": self.schedule.state_dict(),
            "group_was_learning": list(self._group_was_learning),
            "acts": self._acts,
            # (whether the transition that ends at the latest act was learned: a copy or a
            # loaded state must neither learn it again nor refuse to learn it)
            "learned": self.__dict__.get("_learned_at") == self._acts,
        }
        if self.noise is not None and self.node_name == "network":
            state["noise"] = self.noise.state_dict()
        return state

    def set_extra_state(self, state: dict) -> None:
        self.schedule.load_state_dict(state["apca"])
        self._group_was_learning = list(state["group_was_learning"])
        self._acts = int(state["acts"])
        self.__dict__["_learned_at"] = self._acts if state.get("learned") else None
        if "noise" in state and self.noise is not None:
            self.noise.load_state_dict(state["noise"])

    def extra_repr(self) -> str:
        return f"output={self.output_name}, apca_k={self.schedule.k}, groups={self.groups}"
