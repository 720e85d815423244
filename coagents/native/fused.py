"""A network's step as a plan of C ops: the fused execution, in one place.

:class:`Plan` is built by :class:`~coagents.network.CoagentNetwork` for a
network on the CPU in float32. Every node whose kind has a kernel
(:mod:`coagents.native.bindings`) and whose ``kernel`` setting allows it
becomes an op; ``act`` runs the draws (one op) and every node's act, and
``learn`` the credit gates, the critics and the learners, in the network's
order. Consecutive ops form a *segment*, one call into C (``run_plan``),
where the trials are split between threads and each trial goes through all
the segment's ops on one thread. A node without a kernel runs its own torch
code between segments, reading and writing the same tensors.

Binding (:class:`Binder`) checks every tensor handed to C once: its shape,
dtype, device and contiguity, and records it; before every call the plan
checks that each is still the very tensor its node holds (a node moved with
``.to()``, or a tensor replaced, makes the network bind a new plan), so no
other tensor can reach C. Inputs that change every call (the observation,
the rewards and episode ends) are checked at every call.

:class:`FusedNode` runs a single population on its kernel with the node's
own calls (``act``/``learn``), for tests that hold a kernel to the eager code.
"""

from __future__ import annotations

import ctypes
import math
import operator
from itertools import chain

import torch

from coagents import native
from coagents.native.bindings import (
    STRUCTS,
    Bound,
    CopyOutArgs,
    GateArgs,
    Inputs,
    NoiseArgs,
    StreamArgs,
    binding_for,
)
from coagents.native.handoff import CPU, as_c_tensor, ready, ready_layout
from coagents.node import OutputSpec
from coagents.signal_means import signal_means
from coagents.threads import TorchThreads
from coagents.units.base import Population

_i64, _ptr, _u64 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_uint64
F32, LONG, BOOL = torch.float32, torch.long, torch.bool
_data_ptr = torch.Tensor.data_ptr
_training = operator.attrgetter("training")


class Call(ctypes.Structure):
    """``call_t`` (kernels.h): what changes from call to call."""

    _fields_ = [(k, _ptr) for k in ("reward", "terminated", "truncated", "mask")] + [
        ("noise_key", _u64),
        ("noise_position", _u64),
    ]


class Op(ctypes.Structure):
    """``op_t`` (kernels.h)."""

    _fields_ = [("fn", _ptr), ("args", _ptr), ("enabled", _i64)]


_checked_layouts = False


def _check_layouts(lib) -> None:
    """The ctypes mirrors have the sizes of the C structs (once per process)."""
    global _checked_layouts
    if _checked_layouts:
        return
    for name, struct in {**STRUCTS, "call": Call, "op": Op}.items():
        size = lib.struct_size(name.encode())
        if size != ctypes.sizeof(struct):
            raise RuntimeError(
                f"coagents.native: struct {name} is {size} bytes in C but "
                f"{ctypes.sizeof(struct)} in its ctypes mirror; the two must agree"
            )
    _checked_layouts = True


class Slot:
    """A tensor that ops read (a node's output, or an input from outside) and a
    cell holding its data pointer: C reads through the cell, so an input that
    changes every call is repointed in one place."""

    def __init__(self, batch: int, spec: OutputSpec, tensor: torch.Tensor | None = None):
        self.shape = (batch, *spec.shape)
        self.is_long = spec.n_actions is not None
        self.dtype = LONG if self.is_long else F32
        self.width = spec.numel
        self.cell = ctypes.c_void_p(0)
        self.tensor: torch.Tensor | None = None
        if tensor is not None:
            self.point(tensor)

    def point(self, tensor: torch.Tensor) -> None:
        self.tensor = tensor
        self.cell.value = tensor.data_ptr()

    def value(self) -> torch.Tensor:
        """The slot's tensor shaped as the node's output, ``[B, *spec.shape]``."""
        return self.tensor.view(self.shape)


class Wiring:
    """Where a node's op reads from: its input slots, its draws, its credit gates
    ``[B, n]`` bool (``None``: not gated) and, for an actor, its critic's TD error."""

    def __init__(self, inputs, noise=None, active=None, td_error=None):
        self.inputs, self.noise, self.active, self.td_error = inputs, noise, active, td_error


def _described(tensor) -> str:
    """What ``tensor`` is, for an error saying why C cannot take it."""
    if not isinstance(tensor, torch.Tensor):
        return type(tensor).__name__
    said = f"{tensor.dtype} {tuple(tensor.shape)} on {tensor.device}"
    if not tensor.is_contiguous():
        said += ", not contiguous"
    elif tensor.is_neg():
        said += ", a negated view"
    elif tensor.is_cpu and not ready_layout(tensor, tensor.dtype):
        said += f", a {type(tensor).__name__} without storage of its own"
    return said


class Binder:
    """Binds one node: checks each tensor it hands to C and records it for :meth:`Plan.valid`."""

    def __init__(self, owner, name: str, module) -> None:
        self.owner, self.name, self.module = owner, name, module

    def check(self, tensor, shape, dtype, what: str) -> int | None:
        """The data pointer of ``tensor`` after checking it (``None`` for ``None``)."""
        if tensor is None:
            return None
        if not (
            isinstance(tensor, torch.Tensor)
            and tuple(tensor.shape) == tuple(shape)
            and ready_layout(tensor, dtype)
        ):
            got = _described(tensor)
            raise RuntimeError(
                f"node '{self.name}': {what} must be a contiguous CPU {dtype} tensor of shape "
                f"{tuple(shape)} for its kernel, got {got}"
            )
        return tensor.data_ptr()

    def tensor(self, key: str, shape, dtype) -> int:
        """The node's parameter or buffer ``key``, checked and watched."""
        m = self.module
        container = m._parameters if key in m._parameters else m._buffers
        if key not in container:
            raise RuntimeError(f"node '{self.name}' has no tensor '{key}' for its kernel")
        value = container[key]
        if (
            container is m._buffers
            and type(value) is torch.Tensor
            and value.is_cpu
            and value.dtype == dtype
            and not value.is_contiguous()
        ):  # (the eager code keeps some caches as views, q_cur = both[:, 1]: made whole)
            container[key] = value.contiguous()
        pointer = self.check(container[key], shape, dtype, f"'{key}'")
        self.owner.watch(m)
        self.owner.hold(container[key])
        return pointer

    def own(self, shape, dtype) -> torch.Tensor:
        """A tensor of the plan's own (zeros), kept alive with it."""
        value = torch.zeros(shape, dtype=dtype, device=CPU)
        self.owner.keep(value)
        return value

    def keep(self, *objects) -> None:
        """Hold tensors the node keeps outside its buffers (e.g. a basis's bounds): their
        addresses are checked at every call."""
        for value in objects:
            self.owner.hold(value)

    def array(self, ctype, values) -> int:
        array = (ctype * max(len(values), 1))(*values)
        self.owner.keep(array)
        return ctypes.addressof(array)

    def cell(self, slot: Slot) -> int:
        """The address of the cell that holds ``slot``'s data pointer."""
        self.owner.keep(slot)
        return ctypes.addressof(slot.cell)

    def cells(self, slots) -> int:
        return self.array(_ptr, [self.cell(s) for s in slots])

    def inputs(self, slots, module: Population) -> Inputs:
        """``inputs_t`` for a population reading ``slots``."""
        width = sum(s.width for s in slots)
        if width != module.in_features:
            raise RuntimeError(
                f"node '{self.name}': its inputs give {width} features, its weights "
                f"expect {module.in_features}"
            )
        return Inputs(
            n=len(slots),
            src=self.cells(slots),
            width=self.array(_i64, [s.width for s in slots]),
            is_long=self.array(_i64, [int(s.is_long) for s in slots]),
        )


class _Owner:
    """What a plan keeps alive, and the node tensors it must find unchanged at every call."""

    def __init__(self) -> None:
        self._kept: list = []
        self._modules: set[int] = set()
        self._views: list = []  # live views of the watched modules' parameter and buffer dicts
        self._sizes: list[int] = []  # their lengths when bound ...
        self._bound: list = []  # ... and the tensors in them, kept alive (and compared by identity)
        self._held: list = []  # every tensor whose storage C uses (`t.data = x` moves it) ...
        self._pointers: list[int] = []  # ... and its data pointer when bound

    def keep(self, value) -> None:
        self._kept.append(value)

    def watch(self, module) -> None:
        """Check at every call that ``module``'s parameters and buffers are the same
        tensors as now (none replaced, added or removed)."""
        if id(module) in self._modules:
            return
        self._modules.add(id(module))
        for tensors in (module._buffers, module._parameters):
            view = tensors.values()
            self._views.append(view)
            self._sizes.append(len(view))
            self._bound += list(view)

    def hold(self, tensor: torch.Tensor) -> None:
        """Check at every call that ``tensor`` (one C reads or writes) is at its address."""
        self._held.append(tensor)
        self._pointers.append(tensor.data_ptr())
        # its storage too, alive as long as the plan: freed under the tensor (`t.data = x`),
        # the memory could go to a new, smaller storage at the same address, which the
        # pointer comparison would then pass while C wrote past its end
        self._kept.append(tensor.untyped_storage())

    def valid(self) -> bool:
        """Whether every tensor bound is still its node's, at the same address.

        (The number and identities of the watched modules' parameters and
        buffers, and the data pointers of every tensor C uses: a moved node, a
        tensor replaced, added or removed, and a tensor given new storage,
        ``t.data = x``, all fail it. Each check is one pass of C loops, not a
        Python one: this runs at every step of a small network, where
        microseconds count.)
        """
        return (
            list(map(len, self._views)) == self._sizes
            and all(map(operator.is_, chain.from_iterable(self._views), self._bound))
            and list(map(_data_ptr, self._held)) == self._pointers
        )


def _ops(lib, entries) -> tuple:
    """A C array of ops from ``(op name, args struct)`` pairs, and the structs (kept alive)."""
    array = (Op * len(entries))()
    for op, (name, args) in zip(array, entries, strict=True):
        op.fn, op.args, op.enabled = lib.ops[name], ctypes.addressof(args), 1
    return array


class _Segment:
    """Consecutive native ops: one ``run_plan`` call."""

    def __init__(self, lib, entries, work: int):
        self.names = [name for name, _, _ in entries]  # (node names, for paused ops)
        self.ops = _ops(lib, [(op, args) for _, op, args in entries])
        self.args = [args for _, _, args in entries]
        self.address, self.count, self.work = ctypes.addressof(self.ops), len(entries), work
        # the learn ops (an APCA pause skips them; an act op of the same node runs)
        self.learns = [op.endswith("_learn") for _, op, _ in entries]

    def pause(self, paused) -> None:
        for op, name, learns in zip(self.ops, self.names, self.learns, strict=True):
            op.enabled = int(not (learns and name in paused))

    def resume(self) -> None:
        for op in self.ops:
            op.enabled = 1


class Plan(_Owner):
    """The fused step of a :class:`~coagents.network.CoagentNetwork` (see the module docs).

    Build with :meth:`for_network`, which returns ``None`` when no population
    of the network can be fused (it then runs its eager code).
    """

    @classmethod
    def for_network(cls, net) -> Plan | None:
        lib = native.kernels()
        if lib is None or net.device.type != "cpu" or net.dtype != F32:
            for name in net.order:  # kernel="native" anywhere must say why not
                module = net.graph[name].module
                if getattr(module, "kernel", "auto") == "native":
                    native.resolve("native", net.device, net.dtype, name, binding_for(module)[1])
            return None
        fused = {}
        for name in net.order:
            module = net.graph[name].module
            binding, why_not = binding_for(module)
            kernel = getattr(module, "kernel", "auto")
            if native.resolve(kernel, net.device, net.dtype, name, why_not) is not None:
                fused[name] = binding
        if not any(isinstance(net.graph[n].module, Population) for n in fused):
            return None
        noise = net.noise
        if noise is None or noise.lib is None:  # (a torch noise source: nothing to fuse into)
            return None
        return cls(net, lib, fused)

    def __init__(self, net, lib, fused: dict) -> None:
        super().__init__()
        _check_layouts(lib)
        self.net, self.lib, self.fused = net, lib, fused
        self.modules = [net.graph[name].module for name in fused]
        graph, B = net.graph, net.batch_size
        self.batch = B
        self.stream = net.noise
        self.call = Call(noise_key=net.noise.key)
        self.call_address = ctypes.addressof(self.call)
        # -- the draws: one buffer, a [B, ...] view per sampled node, in the network's order
        shapes = [graph[n].module.noise_shape() for n in net._sampled]
        sizes = [math.prod(s) for s in shapes]
        self.noise_total = sum(sizes)
        self.noise_buffer = torch.zeros(max(self.noise_total, 1), dtype=F32, device=CPU)
        parts = self.noise_buffer[: self.noise_total].split(sizes) if sizes else []
        views = [p.view(s) for p, s in zip(parts, shapes, strict=True)]
        self.noise = dict(zip(net._sampled, views, strict=True))
        bases = [sum(sizes[:i]) for i in range(len(sizes))]
        self.noise_args = NoiseArgs(n=len(views))
        binder = Binder(self, "network", None)
        self.noise_args.out = binder.array(_ptr, [v.data_ptr() for v in views])
        self.noise_args.per = binder.array(_i64, [s // B for s in sizes])
        self.noise_args.base = binder.array(_i64, bases)
        # -- slots: where each node's output lives for the ops that read it
        self.obs = Slot(B, net.specs["obs"])
        self.slots: dict[str, Slot] = {"obs": self.obs}
        self.bound: dict[str, Bound] = {}
        # credit gates of fused learners: one [B, n] buffer per gated source
        self.gates: dict[str, torch.Tensor] = {}
        self.python_gates: list = []  # (source, multiplexer, index): a mux without a kernel
        for mux_name in net.multiplexers:
            mux = graph[mux_name].module
            if not mux.gate_credit:
                continue
            for index, source in enumerate(graph[mux_name].inputs[1:]):
                if source in fused and graph[source].module.learns:
                    n = net.specs[source].numel
                    self.gates.setdefault(source, binder.own((B, n), BOOL))
                    if mux_name not in fused:
                        self.python_gates.append((source, mux_name, index))
        self.td_errors: dict[str, torch.Tensor] = {}  # critic -> its TD error [B]
        for name in net.critics:
            if name not in fused:  # an eager critic's errors, copied where fused actors read them
                self.td_errors[name] = binder.own((B,), F32)
        # -- bind every fused node, in the network's order
        for name in net.order:
            wire, module = graph[name], graph[name].module
            if name not in fused:
                continue
            inputs = [self._slot(source) for source in wire.inputs]
            critic = wire.critic
            td_error = None
            if critic is not None:
                td_error = self.td_errors.get(critic)
                if td_error is None:
                    td_error = self.bound[critic].delta
            wiring = Wiring(inputs, self.noise.get(name), self.gates.get(name), td_error)
            bound = fused[name].bind(module, Binder(self, name, module), wiring)
            if bound.delta is not None and module.is_critic:
                self.td_errors[name] = bound.delta
            self.bound[name] = bound
            self.slots[name] = Slot(B, net.specs[name], bound.output)
        # the selectors C indexes sources by that no fused op produced (the observation, an
        # eager node's output): checked before C reads them, as eager indexing would raise
        self.selectors: dict[str, int] = {}
        for mux_name in net.multiplexers:
            selector = graph[mux_name].inputs[0]
            if mux_name in fused and selector not in fused:
                groups = graph[mux_name].module.n_groups
                self.selectors[selector] = min(groups, self.selectors.get(selector, groups))
        self._build_steps()

    def _slot(self, name: str) -> Slot:
        """The slot of ``name``'s output (for an eager node: a copy target, made on first use)."""
        slot = self.slots.get(name)
        if slot is None:
            spec = self.net.specs[name]
            slot = Slot(
                self.batch,
                spec,
                torch.zeros(
                    (self.batch, *spec.shape),
                    dtype=LONG if spec.n_actions is not None else F32,
                    device=CPU,
                ),
            )
            self.slots[name] = slot
            self.copied = getattr(self, "copied", set()) | {name}
        return slot

    def _build_steps(self) -> None:
        """The act and learn sequences: native segments and eager nodes, in order."""
        net, graph = self.net, self.net.graph
        act = [("noise", "noise_act", self.noise_args, 0)] if self.noise_total else []
        for name in net.order:
            bound = self.bound.get(name)
            act.append((name, bound.act, bound.args, bound.work) if bound else (name, None))
        learn = []
        for mux_name in net.multiplexers:
            if mux_name not in self.fused or not graph[mux_name].module.gate_credit:
                continue
            mux = graph[mux_name].module
            sel = mux._buffers["selection_prev"].data_ptr()
            for index, source in enumerate(graph[mux_name].inputs[1:]):
                gate = self.gates.get(source)
                if gate is None:
                    continue
                n = gate.shape[1]
                args = GateArgs(n=n, grouped=int(mux.grouped), index=index, selection_prev=sel)
                args.per_group = n // mux.n_groups if mux.grouped else n
                args.active = gate.data_ptr()
                self.keep(args)
                learn.append((source, "gate_learn", args, 0))
        for name in [*net.critics, *(n for n, _, _ in net._learning)]:
            bound = self.bound.get(name)
            learn.append((name, bound.learn, bound.args, 0) if bound else (name, None))
        self.act_steps = self._segments(act)
        self.learn_steps = self._segments(learn)
        every_node_fused = all(e[1] is not None for e in [*act, *learn])
        self.learn_work = self.batch * sum(b.work for b in self.bound.values())  # all replicas
        copied = getattr(self, "copied", set())
        self.copy_after = {n for n in copied}  # eager nodes whose outputs fused ops read
        # the signals learn returns from fused nodes, in the network's order (critics first)
        order = [*net.critics, *(n for n, _, _ in net._learning)]
        self.fused_signals = [
            (n, self.bound[n].delta)
            for n in order
            if n in self.bound and self.bound[n].delta is not None
        ]
        self.all_fused = all(type(s) is _Segment for s in [*self.act_steps, *self.learn_steps])
        name = net.output_name  # the network's output, when a fused node writes it
        self.output = self.slots[name].value() if name in self.bound else None
        self.finals = [(n, b) for n, b in self.bound.items() if b.final is not None]
        # act then learn for each trial in one call (act_learn), where every node is
        # fused; last, each trial's action and TD errors copied into the caller's tensors
        self.both = None
        if every_node_fused:
            copies = [self.output, *(delta for _, delta in self.fused_signals)]
            src = (_ptr * len(copies))(*(t.data_ptr() for t in copies))
            rows = (_i64 * len(copies))(*(t[0].numel() * t.element_size() for t in copies))
            self.copy_dst = (_ptr * len(copies))()
            self.no_copy_dst = (None,) * len(copies)
            # the table of the signals' mean |delta| (when asked): the signals' rows in it,
            # in their order (the action has none), and a template of its shape
            self.means_rows = (_i64 * len(copies))(-1, *range(len(self.fused_signals)))
            self.all_means_rows, self.means_rows_paused = tuple(self.means_rows), False
            self.signal_names = tuple(name for name, _ in self.fused_signals)
            self.means_like = torch.empty(
                (len(self.fused_signals), self.batch), dtype=torch.float64, device=CPU
            )
            self.copy_args = CopyOutArgs(n=len(copies), src=ctypes.addressof(src), B=self.batch)
            self.copy_args.dst, self.copy_args.row, self.copy_args.means_row = map(
                ctypes.addressof, (self.copy_dst, rows, self.means_rows)
            )
            for kept in (src, rows, self.copy_dst, self.means_rows, self.copy_args):
                self.keep(kept)
            entries = [e[:3] for e in [*act, *learn]] + [("copy", "copy_out", self.copy_args)]
            self.both = _Segment(self.lib, entries, 0)

    def _segments(self, entries) -> list:
        steps, run = [], []
        for entry in entries:
            if entry[1] is None:  # an eager node
                if run:
                    steps.append(_Segment(self.lib, [e[:3] for e in run], sum(e[3] for e in run)))
                    run = []
                steps.append(entry[0])
            else:
                run.append(entry)
        if run:
            steps.append(_Segment(self.lib, [e[:3] for e in run], sum(e[3] for e in run)))
        return steps

    # -- the step --------------------------------------------------------------------------
    def valid(self) -> bool:
        return self.stream is self.net.noise and self.stream.lib is not None and super().valid()

    def nodes_training(self) -> bool:
        """Whether every fused node is in training mode (the kernels act and learn; a node
        put in greedy mode alone, ``node.eval()``, must run its own code)."""
        return all(map(_training, self.modules))

    def any_set(self, flags: torch.Tensor) -> bool:
        """Whether any of the bool ``flags`` ``[B]`` is set: read in C for the CPU bool
        tensors an environment returns (a torch reduction costs more than a small
        network's step spends in Python, its code cold in the cache), else by torch."""
        pointer = ready(flags, BOOL)
        if pointer and flags.numel() == self.batch:
            return bool(self.lib.any_set(pointer, self.batch))
        return bool(flags.any())

    def _run(self, segment: _Segment, work: int) -> None:
        self.lib.run_plan(
            segment.address, segment.count, self.call_address, self.batch, work,
            torch.get_num_threads(),
        )  # fmt: skip

    def act(self, obs: torch.Tensor, noise=None) -> torch.Tensor:
        """The network's act at ``obs`` (draws from the stream unless ``noise`` gives them)."""
        self._point_obs(obs)
        drawn = noise is None
        self._noise(noise)
        values = None
        work = self.learn_work
        for step in self.act_steps:
            if type(step) is _Segment:
                ops = step.ops
                if not drawn and ops[0].fn == self.lib.ops["noise_act"]:
                    ops[0].enabled = 0
                    try:
                        self._run(step, work)
                    finally:
                        ops[0].enabled = 1
                else:
                    self._run(step, work)
                if values is not None:  # (copies taken before this segment: its outputs anew)
                    self._refresh(values, step)
            else:  # a node without a kernel, on its torch code
                values = self._eager_act(step, values)
        if self.output is not None:
            with TorchThreads(1):
                return self.output.clone()
        return values[self.net.output_name]

    def _given_noise(self, noise) -> None:
        """Draws given by name (tests): theirs, the others from the stream (as ``_draws``)."""
        net = self.net
        missing = [n for n in net._sampled if noise.get(n) is None]
        drawn = self.stream.draw([net.graph[n].module.noise_shape() for n in missing])
        for name, value in zip(missing, drawn, strict=True):
            self.noise[name].copy_(value)
        for name, value in noise.items():
            if value is not None and name in self.noise:
                self.noise[name].copy_(value.reshape(self.noise[name].shape))

    def _values(self) -> dict:
        """The outputs so far, for a node's torch code: copies of those C writes. A node
        may keep what it is given (the multiplexer keeps its selector as its selection),
        and C overwrites its buffers at the next call; eager code hands out new tensors."""
        bound = self.bound
        return {
            name: slot.value().clone() if name in bound else slot.value()
            for name, slot in self.slots.items()
            if slot.tensor is not None
        }

    def _refresh(self, values: dict, segment: _Segment) -> None:
        """Copy anew into ``values`` the outputs that ``segment``'s ops have just written
        (an eager node after it must read this step's, not the copy an earlier eager
        node's :meth:`_values` took before the segment ran)."""
        bound, slots = self.bound, self.slots
        for name in segment.names:
            if name in bound and name in slots:
                values[name] = slots[name].value().clone()

    def _eager_act(self, name: str, values):
        if values is None:
            values = self._values()
        wire = self.net.graph[name]
        out = wire.module.act(*[values[i] for i in wire.inputs], noise=self.noise.get(name))
        values[name] = out
        if name in self.selectors:
            self._check_selector(name, out)
        if name in self.copy_after:
            self.slots[name].tensor.view(out.shape).copy_(out)
        return values

    def act_learn(
        self, obs, noise, reward, terminated, truncated, mask, paused, final_pass, means=False,
        copies=True,
    ):  # fmt: skip
        """``act`` then ``learn``, each trial through both in one call: ``(action, signals,
        signal means)``; the means (``means=True``, else ``None``): float64 ``[n_signals, B]``,
        row ``i`` each trial's mean ``|delta|`` of the ``i``-th signal returned; with
        ``copies=False`` the signals' names (a tuple) instead of copies of them.

        For a network whose every node is fused (else the two calls, and the means
        by torch: :func:`signal_means`). A trial's act and learn touch only its
        own tensors, so running them back to back per trial computes exactly what
        the two calls compute one after the other, and the weights and traces
        stream from memory once per step: the act's read of them leaves them in
        cache for the learn. The means are made by the copy-out op (network.c),
        from each trial's TD errors while they are in its thread's cache.
        """
        if self.both is None:
            action = self.act(obs, noise)
            signals = self.learn(reward, terminated, truncated, mask, paused, final_pass)
            table = signal_means(signals, self.batch) if means else None
            return action, signals if copies else tuple(signals), table
        self._point_obs(obs)
        drawn = noise is None
        self._noise(noise)
        finals = self._learn_inputs(reward, terminated, truncated, mask, final_pass)
        action, signals, table = self._fresh_outputs(paused, means, copies)
        both = self.both
        try:
            if paused:
                both.pause(paused)
            if not drawn and self.noise_total:  # (ops[0] is the draws only where there are any)
                both.ops[0].enabled = 0
            self._run(both, self.learn_work)
        finally:
            if paused or not drawn:
                both.resume()
            if truncated is not None or final_pass:  # (_learn_inputs set them)
                for _, bound in self.finals:
                    bound.args.final = None
            self.copy_dst[:] = self.no_copy_dst  # (no stale destination for a later run)
            if table is not None:
                self.copy_args.means = None
        del finals
        return action, signals, table

    def _fresh_outputs(self, paused, means: bool = False, copies: bool = True) -> tuple:
        """The tensors act_learn hands back, new for every call (callers may keep them):
        the action, the TD errors of the nodes not paused (``copies=False``: their names)
        and (``means``) their mean ``|delta|`` table ``[n, B]`` (else ``None``), filled by
        the plan's copy-out op; the copy-out's destinations pointed at them."""
        dst = self.copy_dst
        action = torch.empty_like(self.output)
        dst[0] = action.data_ptr()
        if copies:
            signals = {}
            for i, (name, delta) in enumerate(self.fused_signals, start=1):
                if name in paused:
                    dst[i] = None
                    continue
                signals[name] = torch.empty_like(delta)
                dst[i] = signals[name].data_ptr()
        else:  # names only (their destinations stay None: every call resets them after it)
            names = self.signal_names
            signals = tuple(n for n in names if n not in paused) if paused else names
        if not means:
            return action, signals, None
        if not paused:
            table = torch.empty_like(self.means_like)
            if self.means_rows_paused:  # (the rows of a call with pauses: every row again)
                self.means_rows[:], self.means_rows_paused = self.all_means_rows, False
        else:  # the rows of the signals returned, in their order (a paused node has none)
            table = torch.empty((len(signals), self.batch), dtype=torch.float64, device=CPU)
            rows = iter(range(len(signals)))
            for i, (name, _) in enumerate(self.fused_signals, start=1):
                self.means_rows[i] = -1 if name in paused else next(rows)
            self.means_rows_paused = True
        self.copy_args.means = table.data_ptr()
        return action, signals, table

    def _point_obs(self, obs) -> None:
        """Point the plan's input at ``obs`` (checked: every call), in the dtype C reads it
        in: float32, or int64 for a discrete observation space."""
        B, dtype = self.batch, self.obs.dtype
        pointer = ready(obs, dtype)
        if not pointer:
            obs = as_c_tensor(obs, dtype, "obs")
            pointer = obs.data_ptr()
        if obs.shape[0] != B or obs.numel() != B * self.obs.width:
            raise ValueError(
                f"obs must be [{B}, {', '.join(map(str, self.obs.shape[1:]))}], "
                f"got {tuple(obs.shape)}"
            )
        if "obs" in self.selectors:
            self._check_selector("obs", obs)
        self.obs.cell.value = pointer
        self.obs.tensor = obs

    def _check_selector(self, name: str, values: torch.Tensor) -> None:
        """Raise unless every value of ``name`` selects one of its multiplexers' sources."""
        groups = self.selectors[name]
        if bool(((values < -groups) | (values >= groups)).any()):
            bad = sorted({v for v in values.flatten().tolist() if not -groups <= v < groups})
            raise IndexError(
                f"'{name}' selects a multiplexer's source: its values must be in "
                f"[0, {groups}) (or, counted from the end as torch indexing does, "
                f"[-{groups}, 0)), got {bad[:8]}"
            )

    def _noise(self, noise) -> None:
        """This call's draws: the stream's next stretch, or ``noise`` (tests)."""
        if noise is None:  # (the key too: loading a state may set another)
            stream, call = self.stream, self.call
            call.noise_key, call.noise_position = stream.key, stream.position
            stream.position += self.noise_total
        else:
            self._given_noise(noise)

    def _learn_inputs(self, reward, terminated, truncated, mask, final_pass) -> list:
        """Point the call at learn's per-replica arguments (checked) and the final
        values of truncated replicas; returns what must stay alive for the call."""
        net = self.net
        alive = _point_call(self.call, self.batch, reward, terminated, truncated, mask)
        truncated = alive[2]
        if truncated is not None or final_pass:
            for name, bound in self.finals:
                final = net.graph[name].module._take_final(bound.final, truncated)
                if final is not None:
                    final = as_c_tensor(final, F32, f"node '{name}': the final values")
                    alive.append(final)
                bound.args.final = None if final is None else final.data_ptr()
        return alive

    def learn(self, reward, terminated, truncated, mask, paused, final_pass: bool) -> dict:
        """The network's learn (after its APCA bookkeeping); returns the signals by node."""
        B, net = self.batch, self.net
        alive = self._learn_inputs(reward, terminated, truncated, mask, final_pass)
        reward, terminated, truncated, mask = alive[:4]
        finals = alive[4:]
        if self.all_fused and not paused and not finals and not self.python_gates:
            for step in self.learn_steps:  # (the whole step in C: the common case)
                self._run(step, self.learn_work)
            with TorchThreads(1):
                return {name: delta.clone() for name, delta in self.fused_signals}
        for source, mux_name, index in self.python_gates:
            masks = net.graph[mux_name].module.source_masks(
                [net.specs[s] for s in net.graph[mux_name].inputs[1:]]
            )
            self.gates[source].copy_(masks[index].reshape(B, -1))
        eager_gates = None
        signals: dict[str, torch.Tensor] = {}
        try:
            for step in self.learn_steps:
                if type(step) is _Segment:
                    if paused:
                        step.pause(paused)
                    self._run(step, self.learn_work)
                    continue
                if step in paused:
                    continue
                if eager_gates is None:
                    eager_gates = net._credit_gates()
                wire = net.graph[step]
                td_error = None
                if wire.critic is not None:
                    td_error = signals.get(wire.critic)
                    if td_error is None:
                        td_error = self.td_errors[wire.critic]
                out = wire.module.learn(
                    reward, terminated, truncated, td_error=td_error,
                    active=eager_gates.get(step), mask=mask,
                )  # fmt: skip
                if isinstance(out, torch.Tensor):
                    signals[step] = out
                    if step in self.td_errors and step not in self.bound:
                        self.td_errors[step].copy_(out)
                elif out is not None:
                    signals.update({f"{step}.{k}": v for k, v in out.items()})
        finally:
            if paused:
                for step in self.learn_steps:
                    if type(step) is _Segment:
                        step.resume()
            for _, bound in self.finals:
                bound.args.final = None
        # the signals in the network's order: critics, then learners
        ordered = {}
        for name in [*net.critics, *(n for n, _, _ in net._learning)]:
            bound = self.bound.get(name)
            if bound is not None and bound.delta is not None and name not in paused:
                ordered[name] = bound.delta.clone()
            elif name in signals:
                ordered[name] = signals.pop(name)
            for key in [k for k in signals if k.startswith(f"{name}.")]:
                ordered[key] = signals.pop(key)
        return ordered

    def describe(self) -> dict[str, str]:
        """``{node: "native" | "eager"}`` in the network's order."""
        return {n: "native" if n in self.bound else "eager" for n in self.net.order}


def _point_call(call, B: int, reward, terminated, truncated, mask) -> list:
    """Point ``call`` at learn's ``[B]`` arguments (``truncated`` and ``mask`` may be
    ``None``), each checked as :func:`_per_replica` checks it; returns the four tensors
    (``None`` where not given), to keep alive for the call."""
    reward, call.reward = _per_replica(reward, F32, B, "reward")
    terminated, call.terminated = _per_replica(terminated, BOOL, B, "terminated")
    if truncated is None:
        call.truncated = None
    else:
        truncated, call.truncated = _per_replica(truncated, BOOL, B, "truncated")
    if mask is None:
        call.mask = None
    else:
        mask, call.mask = _per_replica(mask, BOOL, B, "mask")
    return [reward, terminated, truncated, mask]


def _per_replica(value, dtype, B: int, name: str) -> tuple[torch.Tensor, int]:
    """A ``[B]`` argument of learn as a contiguous CPU tensor of ``dtype`` (checked every
    call) and its data pointer."""
    pointer = ready(value, dtype)
    if pointer and value.shape == (B,):
        return value, pointer  # (what the trainer passes: every check in one go)
    value = as_c_tensor(value, dtype, f"learn(): {name}")  # (a list or an array too, as eager)
    if value.shape != (B,):
        if value.numel() != B:
            raise ValueError(f"learn(): {name} must have shape ({B},), got {tuple(value.shape)}")
        value = value.reshape(B)
    return value, value.data_ptr()


# -- one population on its kernel ----------------------------------------------------------


class FusedNode(_Owner):
    """A built population run on its kernel through the node's own calls.

    ``act(*inputs, noise=)``, ``learn(reward, terminated, truncated, td_error=,
    active=, mask=)`` as the node's; every other attribute (``weight``,
    ``act_final``, ``state_dict``, ``eval``...) is the node's own. Inputs,
    draws, gates and TD errors are copied into the kernel's buffers at each
    call. For tests that hold a kernel to the eager code it replaces; a
    network binds its nodes itself (:class:`Plan`).
    """

    @classmethod
    def wrap(cls, node, required: bool = False):
        lib = native.kernels()
        binding, why_not = binding_for(node)
        weight = node._parameters.get("weight")
        device = weight.device if weight is not None else torch.device("cpu")
        dtype = weight.dtype if weight is not None else F32
        kernel = "native" if required else getattr(node, "kernel", "auto")
        if not isinstance(node, Population) and why_not is None:
            why_not = "only populations run alone on their kernels"
        if native.resolve(kernel, device, dtype, node.node_name, why_not) is None or lib is None:
            return node
        return cls(node, binding, lib)

    def __init__(self, node, binding, lib) -> None:
        super().__init__()
        _check_layouts(lib)
        self.__dict__.update(node=node, binding=binding, lib=lib, bound=None)
        self.call = Call()
        B = node.batch_size
        stochastic = binding.stochastic
        self.noise = torch.zeros(node.noise_shape(), dtype=F32, device=CPU) if stochastic else None
        self.active = torch.zeros(B, node.n_units, dtype=BOOL, device=CPU)
        self.td_error = torch.zeros(B, dtype=F32, device=CPU)

    def __getattr__(self, name):
        return getattr(self.__dict__["node"], name)

    @property
    def __class__(self):  # a proxy: isinstance(fused, QLambda) holds as for the node
        return type(self.__dict__["node"])

    def _bind(self, inputs) -> None:
        node, B = self.node, self.node.batch_size
        flats = [value.reshape(B, -1) for value in inputs]
        self.slots = [
            Slot(B, OutputSpec((f.shape[1],), n_actions=2 if not f.is_floating_point() else None))
            for f in flats
        ]
        for slot in self.slots:
            slot.point(torch.zeros(slot.shape, dtype=slot.dtype, device=CPU))
        wiring = Wiring(self.slots, self.noise, self.active, self.td_error)
        _Owner.__init__(self)
        self.bound = self.binding.bind(node, Binder(self, node.node_name, node), wiring)
        self.acts = _ops(self.lib, [(self.bound.act, self.bound.args)])
        self.learns = _ops(self.lib, [(self.bound.learn, self.bound.args)])

    def _run(self, ops) -> None:
        self.lib.run_plan(
            ctypes.addressof(ops), 1, ctypes.addressof(self.call), self.node.batch_size,
            self.bound.work, torch.get_num_threads(),
        )  # fmt: skip

    def act(self, *inputs, noise=None):
        node = self.node
        if not node.training:
            return node.act(*inputs)
        if getattr(node, "state_independent", False):
            inputs = ()
        node._check_input_width(sum(v[0].numel() for v in inputs))
        if self.bound is None or not self.valid() or len(inputs) != len(self.slots):
            self._bind(inputs)
        for slot, value in zip(self.slots, inputs, strict=True):
            slot.tensor.copy_(value.reshape(slot.shape))
        if self.noise is not None:
            if noise is None:
                noise = torch.rand(self.noise.shape, dtype=F32, device=CPU)
            self.noise.copy_(noise.reshape(self.noise.shape))
        self._run(self.acts)
        return self.bound.output.clone()

    def learn(self, reward, terminated, truncated=None, *, td_error=None, active=None, mask=None):
        node, B = self.node, self.node.batch_size
        if not node.training:
            node._check_training()
        if node.needs_td_error and td_error is None:
            return node.learn(reward, terminated, truncated, td_error=None)  # (its error)
        alive = _point_call(self.call, B, reward, terminated, truncated, mask)
        truncated = alive[2]
        args = self.bound.args
        final = None
        if self.bound.final is not None:
            final = node._take_final(self.bound.final, truncated)
            if final is not None:
                final = as_c_tensor(final, F32, f"node '{node.node_name}': the final values")
            args.final = None if final is None else final.data_ptr()
        if td_error is not None:
            self.td_error.copy_(td_error)
        if active is not None:
            self.active.copy_(active.expand(B, *node.unit_shape).reshape(B, -1))
        args.active = self.active.data_ptr() if active is not None else None
        try:
            self._run(self.learns)
        finally:
            if self.bound.final is not None:
                args.final = None
        return None if self.bound.delta is None else self.bound.delta.clone()


def stream_seconds(net, repeats: int = 20) -> float:
    """The best time of one pass over every fused population's weights and traces.

    Each float read and written once, the trials split between threads as a
    plan splits them: the memory traffic a learning step cannot do without
    (the benchmark's bound).
    """
    import time

    lib = native.kernels()
    pairs = []
    for module in net.graph.values():
        module = module.module
        if isinstance(module, Population) and "trace" in module._buffers:
            pairs.append((module._parameters["weight"], module._buffers["trace"]))
    B = net.batch_size
    args = StreamArgs(n_arrays=len(pairs), c=0.0, d=1.0)
    keep = [(_ptr * len(pairs))(*[w.data_ptr() for w, _ in pairs]),
            (_ptr * len(pairs))(*[z.data_ptr() for _, z in pairs]),
            (_i64 * len(pairs))(*[w.numel() // B for w, _ in pairs])]  # fmt: skip
    args.w, args.z, args.per = (ctypes.addressof(a) for a in keep)
    work = sum(2 * w.numel() for w, _ in pairs)
    best = math.inf
    for _ in range(repeats + 1):
        start = time.perf_counter()
        lib.stream_pass(ctypes.addressof(args), B, work, torch.get_num_threads())
        best = min(best, time.perf_counter() - start)
    return best
