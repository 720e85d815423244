"""Which node kinds have a kernel, and how each binds its tensors to its C op.

A binding is the whole of what a node kind needs to run fused: the
``ctypes`` mirror of its C argument struct (``qlambda.c``, ``critic.c``,
``bernoulli.c``, ``network.c``), the reason a configuration has no kernel,
and :meth:`Binding.bind`, which points the struct at the node's tensors
through a :class:`~coagents.native.fused.Binder` (every tensor checked there:
shape, dtype, device, contiguity). The node classes themselves hold only
their eager torch code. ``docs/native.md`` walks through adding one.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field

import torch

from coagents.nodes.basis import BasisNode
from coagents.nodes.multiplexer import Multiplexer
from coagents.units.actor import BernoulliActor
from coagents.units.critic import TDCritic
from coagents.units.q_lambda import QLambda

_i64, _ptr = ctypes.c_int64, ctypes.c_void_p
F32, LONG, BOOL = torch.float32, torch.long, torch.bool


class Inputs(ctypes.Structure):
    """``inputs_t`` (kernels.h): where a population reads its input vector from."""

    _fields_ = [("n", _i64), ("src", _ptr), ("width", _ptr), ("is_long", _ptr)]


@dataclass
class Bound:
    """A node bound to its kernel.

    Attributes:
        act, learn: the op names of its C functions (``learn`` ``None``: it does not learn).
        args: its argument struct (one for both ops).
        output: the tensor its output is written to, ``[B, *spec.shape]``.
        delta: the tensor its ``learn`` writes its TD errors to (``None``: it returns none).
        final: the ``__dict__`` key under which its ``act_final`` caches the
            bootstrap values of truncated replicas (``None``: it bootstraps from nothing).
        work: float updates per replica per step (it decides the threads).
    """

    act: str
    args: ctypes.Structure
    output: torch.Tensor
    learn: str | None = None
    delta: torch.Tensor | None = None
    final: str | None = None
    work: int = 0
    keep: list = field(default_factory=list)


class Binding:
    """How one node kind runs fused. Subclasses set ``kind`` and implement both methods."""

    kind: type = object
    #: the node's ``act`` draws noise of ``module.noise_shape()`` that the kernel reads
    stochastic: bool = False

    def unsupported(self, module) -> str | None:
        """Why this configuration of the node has no kernel, or ``None`` when it has one."""
        return None

    def bind(self, module, b, wiring) -> Bound:
        """Point the op's struct at ``module``'s tensors (through binder ``b``).

        ``wiring`` says where its inputs, draws, credit gates and TD error come
        from (:class:`~coagents.native.fused.Wiring`).
        """
        raise NotImplementedError


# -- Q(lambda) -------------------------------------------------------------------------


class QLambdaArgs(ctypes.Structure):
    """``qlambda_t`` (qlambda.c)."""

    _fields_ = (
        [(name, _i64) for name in ("D", "n", "A", "k")]
        + [("inputs", Inputs)]
        + [
            (name, _ptr)
            for name in (
                "x_prev",
                "x_cur",
                "weight",
                "trace",
                "alpha",
                "gamma",
                "lam",
                "epsilon",
                "a_prev",
                "a_cur",
                "q_cur",
                "q_max",
                "q_sa_prev",
                "greedy_cur",
                "noise",
            )
        ]  # fmt: skip
        + [(name, _i64) for name in ("tie_random", "replacing", "normalize", "sarsa")]
        + [(name, _ptr) for name in ("active", "final", "delta")]
    )


class QLambdaBinding(Binding):
    kind = QLambda
    stochastic = True

    def unsupported(self, module: QLambda) -> str | None:
        if module.exploration != "epsilon_greedy":
            return f"{module.exploration} exploration has no kernel (epsilon_greedy has)"
        return None

    def bind(self, m: QLambda, b, wiring) -> Bound:
        B, D, n, A = m.batch_size, m.input_dim, m.n_units, m.n_actions
        k = m.noise_shape()[-1]
        args = QLambdaArgs(D=D, n=n, A=A, k=k, inputs=b.inputs(wiring.inputs, m))
        for key in ("x_prev", "x_cur"):
            setattr(args, key, b.tensor(key, (B, D), F32))
        args.weight = b.tensor("weight", (B, D, n * A), F32)
        args.trace = b.tensor("trace", (B, D, n * A), F32)
        for key in ("alpha", "gamma", "lam", "epsilon"):
            setattr(args, key, b.tensor(key, (B, n), F32))
        args.a_prev = b.tensor("a_prev", (B, n), LONG)
        args.a_cur = b.tensor("a_cur", (B, n), LONG)
        args.q_cur = b.tensor("q_cur", (B, n, A), F32)
        args.q_max = b.tensor("q_max_cur", (B, n), F32)
        args.q_sa_prev = b.tensor("q_sa_prev", (B, n), F32)
        args.greedy_cur = b.tensor("greedy_cur", (B, n), BOOL)
        args.noise = b.check(wiring.noise, (B, n, k), F32, "its draws")
        args.tie_random = int(m.tie_break == "random")
        args.replacing = int(m.traces == "replacing")
        args.normalize = int(m.normalize_step)
        args.sarsa = int(m.algorithm == "sarsa")
        args.active = b.check(wiring.active, (B, n), BOOL, "its credit gates")
        delta = b.own((B, n), F32)
        args.delta = delta.data_ptr()
        output = m._buffers["a_cur"].view(B, *m.unit_shape)
        return Bound(
            "qlambda_act", args, output, "qlambda_learn", delta, "_final_target", 2 * D * n * A
        )


# -- the TD critic -----------------------------------------------------------------------


class CriticArgs(ctypes.Structure):
    """``critic_t`` (critic.c)."""

    _fields_ = (
        [("D", _i64), ("inputs", Inputs)]
        + [(k, _ptr) for k in ("x_prev", "x_cur", "weight", "trace", "alpha", "gamma", "lam")]
        + [("replacing", _i64), ("normalize", _i64)]
        + [(k, _ptr) for k in ("value", "final", "delta")]
    )


class CriticBinding(Binding):
    kind = TDCritic

    def bind(self, m: TDCritic, b, wiring) -> Bound:
        B, D = m.batch_size, m.input_dim
        args = CriticArgs(D=D, inputs=b.inputs(wiring.inputs, m))
        for key in ("x_prev", "x_cur", "weight", "trace"):
            setattr(args, key, b.tensor(key, (B, D), F32))
        for key in ("alpha", "gamma", "lam"):
            setattr(args, key, b.tensor(key, (B, 1), F32))
        args.replacing = int(m.traces == "replacing")
        args.normalize = int(m.normalize_step)
        value, delta = b.own((B, 1), F32), b.own((B,), F32)
        args.value, args.delta = value.data_ptr(), delta.data_ptr()
        return Bound("critic_act", args, value, "critic_learn", delta, "_final_value", 2 * D)


# -- Bernoulli actors --------------------------------------------------------------------


class BernoulliArgs(ctypes.Structure):
    """``bernoulli_t`` (bernoulli.c)."""

    _fields_ = (
        [("D", _i64), ("n", _i64), ("inputs", Inputs)]
        + [
            (k, _ptr)
            for k in (
                "x_prev",
                "x_cur",
                "weight",
                "trace",
                "alpha",
                "gamma",
                "lam",
                "p_prev",
                "p_cur",
                "a_prev",
                "a_cur",
                "noise",
                "active",
                "td_error",
            )
        ]  # fmt: skip
    )


class BernoulliBinding(Binding):
    kind = BernoulliActor
    stochastic = True

    def bind(self, m: BernoulliActor, b, wiring) -> Bound:
        B, D, n = m.batch_size, m.input_dim, m.n_units
        inputs = [] if m.state_independent else wiring.inputs  # (as _Actor._read)
        args = BernoulliArgs(D=D, n=n, inputs=b.inputs(inputs, m))
        for key in ("x_prev", "x_cur"):
            setattr(args, key, b.tensor(key, (B, D), F32))
        for key in ("weight", "trace"):
            setattr(args, key, b.tensor(key, (B, n, D), F32))
        for key in ("alpha", "gamma", "lam", "p_prev", "p_cur"):
            setattr(args, key, b.tensor(key, (B, n), F32))
        args.a_prev = b.tensor("a_prev", (B, n), LONG)
        args.a_cur = b.tensor("a_cur", (B, n), LONG)
        args.noise = b.check(wiring.noise, (B, n), F32, "its draws")
        args.active = b.check(wiring.active, (B, n), BOOL, "its credit gates")
        args.td_error = b.check(wiring.td_error, (B,), F32, "its critic's TD error")
        output = m._buffers["a_cur"].view(B, *m.unit_shape)
        return Bound("bernoulli_act", args, output, "bernoulli_learn", work=2 * n * D)


# -- structural nodes --------------------------------------------------------------------


class BasisArgs(ctypes.Structure):
    """``basis_t`` (network.c)."""

    _fields_ = [("d", _i64), ("constant", _i64)] + [
        (k, _ptr) for k in ("src", "low", "span", "out")
    ]


class BasisBinding(Binding):
    kind = BasisNode

    def unsupported(self, module: BasisNode) -> str | None:
        config = module.config
        if config["kind"] != "identity":
            return f"the {config['kind']} basis has no kernel (the identity basis has)"
        if config["out_of_bounds"] != "clip":
            return "out_of_bounds='raise' has no kernel (it raises from the torch code)"
        return None

    def bind(self, m: BasisNode, b, wiring) -> Bound:
        B, basis = m.batch_size, m.basis
        (source,) = wiring.inputs
        if source.is_long:
            raise RuntimeError(f"node '{b.name}': the identity basis reads a real input")
        low = b.check(basis.low, (basis.d,), F32, "basis.low")
        span = b.check(basis.span, (basis.d,), F32, "basis.span")
        b.keep(basis.low, basis.span)
        out = b.own((B, *m.output.shape), F32)
        args = BasisArgs(d=basis.d, constant=int(basis.constant), low=low, span=span)
        args.src, args.out = b.cell(source), out.data_ptr()
        return Bound("basis_act", args, out)


class MuxArgs(ctypes.Structure):
    """``mux_t`` (network.c)."""

    _fields_ = [(k, _i64) for k in ("G", "width", "size", "grouped")] + [
        (k, _ptr) for k in ("src", "selection_prev", "selection_cur", "out")
    ]


class MuxBinding(Binding):
    kind = Multiplexer

    def bind(self, m: Multiplexer, b, wiring) -> Bound:
        B, G = m.batch_size, m.n_groups
        selector, *sources = wiring.inputs
        if not selector.is_long or selector.width != 1:
            raise RuntimeError(f"node '{b.name}': the selector must be one int64 per replica")
        if len({s.is_long for s in sources}) != 1:
            raise RuntimeError(f"node '{b.name}': the sources must share a dtype")
        width = m.output.numel
        grouped = int(m.grouped)
        if (sources[0].width != G * width) if grouped else any(s.width != width for s in sources):
            raise RuntimeError(f"node '{b.name}': the sources do not have {G} x {width} entries")
        dtype = LONG if sources[0].is_long else F32
        out = b.own((B, *m.output.shape), dtype)
        args = MuxArgs(G=G, width=width, size=out.element_size(), grouped=grouped)
        args.src = b.cells([selector, *sources])
        args.selection_prev = b.tensor("selection_prev", (B,), LONG)
        args.selection_cur = b.tensor("selection_cur", (B,), LONG)
        args.out = out.data_ptr()
        return Bound("mux_act", args, out)


#: node class -> its binding (exact classes: a subclass may change the rule)
BINDINGS: dict[type, Binding] = {
    binding.kind: binding
    for binding in (QLambdaBinding(), CriticBinding(), BernoulliBinding(), BasisBinding(),
                    MuxBinding())
}  # fmt: skip


def binding_for(module) -> tuple[Binding | None, str | None]:
    """``(binding, None)`` for a node with a kernel, else ``(None, why not)``."""
    binding = BINDINGS.get(type(module))
    if binding is None:
        return None, f"{type(module).__name__} has no kernel"
    return binding, binding.unsupported(module)


# -- the plan's own ops (network.c) --------------------------------------------------------


class NoiseArgs(ctypes.Structure):
    _fields_ = [("n", _i64), ("out", _ptr), ("per", _ptr), ("base", _ptr)]


class GateArgs(ctypes.Structure):
    _fields_ = [(k, _i64) for k in ("n", "grouped", "per_group", "index")] + [
        ("selection_prev", _ptr),
        ("active", _ptr),
    ]


class CopyOutArgs(ctypes.Structure):
    _fields_ = [("n", _i64), ("src", _ptr), ("dst", _ptr), ("row", _ptr)] + [
        ("means", _ptr),
        ("means_row", _ptr),
        ("B", _i64),
    ]


class StreamArgs(ctypes.Structure):
    _fields_ = [("n_arrays", _i64), ("w", _ptr), ("z", _ptr), ("per", _ptr)] + [
        ("c", ctypes.c_float),
        ("d", ctypes.c_float),
    ]


#: the argument structs, by their name in network.c's struct_size()
STRUCTS = {
    "inputs": Inputs,
    "qlambda": QLambdaArgs,
    "critic": CriticArgs,
    "bernoulli": BernoulliArgs,
    "basis": BasisArgs,
    "mux": MuxArgs,
    "noise": NoiseArgs,
    "gate": GateArgs,
    "stream": StreamArgs,
    "copy_out": CopyOutArgs,
}
