"""The coagent network: a graph of nodes, evaluated in topological order.

A network is built from a spec that maps node names to

- ``module``: a :class:`~coagents.node.Node` (a unit population, a structural
  node or another network);
- ``inputs``: the names of the nodes it reads, in order (``"obs"`` is the
  network's own input);
- ``critic``: for units that learn from a broadcast TD error, the name of the
  critic node that supplies it.

In Python::

    net = CoagentNetwork(
        nodes={
            "features": Node(QLambda(1000, 2), inputs=["obs"]),
            "critic": Node(TDCritic(), inputs=["features"]),
            "agent": Node(SoftmaxActor(1, 10), inputs=["features"], critic="critic"),
            ...
        },
        output="agent",
    )
    net.setup(env.observation_space, env.action_space, batch_size=30, seed=0)

or from YAML through Hydra (``conf/network/*.yaml``), where each ``module`` is
a ``_target_``. Everything is checked when the network is set up: unknown
input names, cycles, shapes and action spaces that do not fit, units without
a learning signal; each error names the node.

A step (:meth:`act` then :meth:`learn`) follows Algorithm 1: ``act`` samples
every node's output for the new observation; ``learn`` first lets every
critic compute its TD error, then every learning node applies its local
rule to the transition just completed. There is no backpropagation between
nodes: their outputs are sampled tensors and every update is local.

APCA(k): ``apca={"k": k, "groups": [[agent nodes], [coagent nodes], ...]}``
assigns learning nodes to groups that take turns by
:class:`~coagents.apca.APCASchedule` (Algorithm 1 has two groups: the agent
first, then the coagents). Nodes in no group, and critics always, learn every
step: a critic evaluates the current joint policy, whichever part of it is
changing. When a group's turn begins its eligibility traces are cleared, so
credit never flows across a block in which the group did not learn.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import torch
from gymnasium import spaces

from coagents.apca import APCASchedule
from coagents.node import BuildContext, OutputSpec
from coagents.node import Node as NodeBase
from coagents.nodes.multiplexer import Multiplexer
from coagents.noise import UniformNoise
from coagents.spaces import check_action_space, spec_from_space

INPUT = "obs"


@dataclass
class Node:
    """One entry of a network spec: a module, the names it reads, its critic."""

    module: NodeBase
    inputs: list[str] = field(default_factory=list)
    critic: str | None = None


def _as_node(name: str, entry) -> Node:
    if isinstance(entry, Node):
        node = entry
    elif isinstance(entry, NodeBase):
        node = Node(entry)
    elif isinstance(entry, Mapping):
        unknown = set(entry) - {"module", "inputs", "critic"}
        if unknown:
            raise ValueError(
                f"node '{name}': unknown keys {sorted(unknown)}; expected module, inputs, critic"
            )
        if "module" not in entry:
            raise ValueError(f"node '{name}': missing 'module'")
        node = Node(entry["module"], list(entry.get("inputs") or []), entry.get("critic"))
    else:
        raise TypeError(
            f"node '{name}': expected a Node, a node module or a mapping, got {entry!r}"
        )
    if not isinstance(node.module, NodeBase):
        raise TypeError(
            f"node '{name}': module must be a coagents node (Population, Multiplexer, ...), "
            f"got {type(node.module).__name__}"
        )
    if isinstance(node.inputs, str) or not isinstance(node.inputs, Sequence):
        raise TypeError(f"node '{name}': inputs must be a list of node names, got {node.inputs!r}")
    node.inputs = [str(i) for i in node.inputs]
    return node


def _topological_order(graph: dict[str, Node]) -> list[str]:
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
        raise ValueError(f"the network has a cycle through nodes {stuck}")
    return order


class CoagentNetwork(NodeBase):
    """A coagent network; a learner, and itself a node of bigger networks.

    Args:
        nodes: ``{name: Node | mapping(module=, inputs=, critic=) | module}``.
        output: the node whose output is the network's action.
        apca: ``{"k": int, "groups": [[names], ...]}`` or an
            :class:`~coagents.apca.APCASchedule` (default: APCA(0), no groups).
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
        graph = {str(name): _as_node(str(name), entry) for name, entry in nodes.items()}
        if INPUT in graph:
            raise ValueError(f"'{INPUT}' names the network input and cannot be a node name")
        for name, node in graph.items():
            for source in node.inputs:
                if source != INPUT and source not in graph:
                    raise ValueError(
                        f"node '{name}': unknown input '{source}'; known: {[INPUT, *sorted(graph)]}"
                    )
        if output not in graph:
            raise ValueError(f"output '{output}' is not a node; nodes: {sorted(graph)}")
        self._check_learning_signals(graph)
        self.order = _topological_order(graph)
        self.graph = graph
        self.output_name = output
        self.nodes = torch.nn.ModuleDict({name: graph[name].module for name in self.order})
        self.schedule, self.groups = self._parse_apca(apca, graph)
        self.critics = [n for n in self.order if graph[n].module.is_critic]
        self.noise: UniformNoise | None = None  # run-time draws, from setup()
        self._acts = 0  # act() calls since setup; learn() needs two (one transition)
        self.multiplexers = [n for n in self.order if isinstance(graph[n].module, Multiplexer)]
        self._group_was_learning = [True] * len(self.groups)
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
    def _check_learning_signals(graph: dict[str, Node]) -> None:
        for name, node in graph.items():
            module = node.module
            if node.critic is None:
                if module.needs_td_error:
                    raise ValueError(
                        f"node '{name}' ({type(module).__name__}) learns from a broadcast TD "
                        "error but is wired to no critic; set critic=<name of a critic node>"
                    )
                continue
            if node.critic not in graph:
                raise ValueError(f"node '{name}': unknown critic '{node.critic}'")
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
    def _parse_apca(apca, graph: dict[str, Node]) -> tuple[APCASchedule, list[list[str]]]:
        if apca is None:
            return APCASchedule(k=0, n_groups=1), []
        if isinstance(apca, APCASchedule):
            return apca, []
        unknown = set(apca) - {"k", "groups"}
        if unknown:
            raise ValueError(f"apca: unknown keys {sorted(unknown)}; expected k, groups")
        groups = [list(g) for g in (apca.get("groups") or [])]
        seen: dict[str, int] = {}
        for index, group in enumerate(groups):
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
        schedule = APCASchedule(k=int(apca.get("k", 0)), n_groups=max(len(groups), 1))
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
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        device = torch.device(device)
        build_generator = torch.Generator().manual_seed(int(seed))
        noise = UniformNoise(int(seed) + 1, device, dtype)
        ctx = BuildContext(batch_size, device, dtype, build_generator, "network", noise)
        self.build([spec_from_space(observation_space)], ctx)
        if action_space is not None:
            check_action_space(self.output, action_space, f"network output '{self.output_name}'")
        return self

    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        self._begin_build(ctx)
        if len(inputs) != 1:
            raise ValueError(f"node '{ctx.name}' (CoagentNetwork) takes exactly one input")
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
        return self.output

    # -- the learner protocol ---------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: torch.Tensor, noise: Mapping[str, torch.Tensor] | None = None):
        """Sample every node for observation ``obs`` ``[B, ...]``; returns the output node's.

        ``noise`` optionally gives the uniform draws of stochastic nodes by name
        (shapes from each node's ``noise_shape()``), for reproducible tests.
        """
        if self.output is None:
            raise RuntimeError("the network is not set up; call setup(...) first")
        values: dict[str, torch.Tensor] = {INPUT: obs}
        self.__dict__["_acts"] += 1  # (past nn.Module.__setattr__: this is the hot path)
        shapes = [module.noise_shape() for module in self._sampled_modules]
        if noise is None:
            draws = dict(zip(self._sampled, self.noise.draw(shapes), strict=True))
        else:
            missing = [i for i, name in enumerate(self._sampled) if noise.get(name) is None]
            drawn = self.noise.draw([shapes[i] for i in missing])
            draws = {self._sampled[i]: d for i, d in zip(missing, drawn, strict=True)}
            draws.update({k: v for k, v in noise.items() if v is not None})
        for name, module, inputs in self._acting:
            values[name] = module.act(*[values[i] for i in inputs], noise=draws.get(name))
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

    @torch.no_grad()
    def learn(
        self,
        reward: torch.Tensor,
        done: torch.Tensor,
        *,
        td_error: torch.Tensor | None = None,
        active: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Apply every local rule to the last transition; returns the TD errors by node."""
        if self._acts < 2:
            raise RuntimeError(
                "learn() needs a transition: call act() on the first observation and again on "
                "the next one before learning (Algorithm 1 samples a' before the update)"
            )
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

        gates = self._credit_gates()
        signals: dict[str, torch.Tensor] = {}
        for name in self.critics:
            signals[name] = self.graph[name].module.learn(reward, done, mask=mask)
        for name, module, critic in self._learning:
            if name in paused:
                continue
            out = module.learn(
                reward,
                done,
                td_error=signals[critic] if critic is not None else None,
                active=gates.get(name),
                mask=mask,
            )
            if isinstance(out, torch.Tensor):
                signals[name] = out
            elif isinstance(out, Mapping):
                signals.update({f"{name}.{k}": v for k, v in out.items()})
        self.schedule.advance()
        return signals

    def reset(self, mask: torch.Tensor) -> None:
        for module in self.nodes.values():
            module.reset(mask)

    # -- state --------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        state = {
            "apca": self.schedule.state_dict(),
            "group_was_learning": list(self._group_was_learning),
            "acts": self._acts,
        }
        if self.noise is not None and self.node_name == "network":
            state["noise"] = self.noise.state_dict()
        return state

    def set_extra_state(self, state: dict) -> None:
        self.schedule.load_state_dict(state["apca"])
        self._group_was_learning = list(state["group_was_learning"])
        self._acts = int(state["acts"])
        if "noise" in state and self.noise is not None:
            self.noise.load_state_dict(state["noise"])

    def extra_repr(self) -> str:
        return f"output={self.output_name}, apca_k={self.schedule.k}, groups={self.groups}"
