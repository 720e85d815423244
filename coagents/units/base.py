"""Shared machinery of unit populations: input caching, bias, hyperparameters.

A population holds ``n`` independent units of one kind for ``B`` replicas.
All units of a population read the same input vector (the concatenation of
the node's inputs, flattened, plus an optional constant bias entry), so one
batched matrix product evaluates the whole population.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from coagents import native
from coagents.hyper import sample_hyper
from coagents.node import BuildContext, Node, OutputSpec


def _as_unit_shape(n_units: int | Sequence[int], name: str) -> tuple[int, ...]:
    shape = (n_units,) if isinstance(n_units, int) else tuple(int(d) for d in n_units)
    if not shape or any(isinstance(d, bool) or d < 1 for d in shape):
        raise ValueError(f"{name}: n_units must be a positive int or shape, got {n_units!r}")
    return shape


class Population(Node):
    """Base class of populations of linear units over a shared input vector.

    Args:
        n_units: number of units, or a shape such as ``(10, 50)`` (ten motor
            primitives of 50 actuator units each); the output has this shape.
        bias: append a constant 1 to the input vector.
        in_features: the expected input length (without the bias); ``None``
            infers it from the node's inputs at build time, an int is checked.
        init_std: initial weights are drawn ``N(0, init_std^2)`` (0: zeros).
        kernel: ``"auto"``, ``"native"`` or ``"eager"``: whether a network
            may run the population on its fused C kernel or must run this
            torch code (see :mod:`coagents.native`); populations without a
            kernel accept ``"auto"`` and ``"eager"`` (``"native"`` is an
            error when the network is set up).

    Buffers common to all populations (per replica ``b``; ``D`` = input
    length including the bias):

    - ``x_prev``, ``x_cur``: ``[B, D]`` the input at the previous and the
      current step (Algorithm 1's ``s`` and ``s'``).
    """

    learns = True

    def __init__(
        self,
        n_units: int | Sequence[int] = 1,
        *,
        bias: bool = True,
        in_features: int | None = None,
        init_std: float = 0.0,
        kernel: str = "auto",
    ) -> None:
        super().__init__()
        self.kernel = native.check_kernel(kernel, type(self).__name__)
        self.unit_shape = _as_unit_shape(n_units, type(self).__name__)
        self.n_units = math.prod(self.unit_shape)
        self.bias = bool(bias)
        self.declared_in_features = in_features
        if not (math.isfinite(init_std) and init_std >= 0):  # (NaN fails no comparison)
            raise ValueError(
                f"{type(self).__name__}: init_std must be a finite number >= 0, got {init_std}"
            )
        self.init_std = float(init_std)
        self.in_features = 0
        self.input_dim = 0

    # -- build helpers ----------------------------------------------------------------
    def _build_inputs(self, inputs: list[OutputSpec], ctx: BuildContext, *, used: bool = True):
        """Work out the input length and allocate the input caches."""
        self._begin_build(ctx)
        n_in = sum(spec.features for spec in inputs) if used else 0
        if self.declared_in_features is not None and self.declared_in_features != n_in:
            shapes = ", ".join(spec.describe() for spec in inputs) or "none"
            raise ValueError(
                f"node '{ctx.name}': in_features={self.declared_in_features} but its inputs "
                f"provide {n_in} features (inputs: {shapes})"
            )
        self.in_features = n_in
        self.input_dim = n_in + int(self.bias)
        if self.input_dim == 0:
            raise ValueError(
                f"node '{ctx.name}': no inputs and bias=False leaves the units nothing to read"
            )
        x = torch.zeros(ctx.batch_size, self.input_dim, device=ctx.device, dtype=ctx.dtype)
        if self.bias:
            x[:, -1] = 1.0
        self.register_buffer("x_prev", x.clone())
        self.register_buffer("x_cur", x)

    def _hyper(self, spec, ctx: BuildContext, name: str, shape=None, **limits) -> torch.Tensor:
        """Draw a per-unit hyperparameter ``[B, n_units]`` (or ``shape``) and register it."""
        shape = (ctx.batch_size, self.n_units) if shape is None else shape
        value = sample_hyper(
            spec,
            shape,
            ctx.generator,
            name=f"{ctx.name}.{name}",
            dtype=ctx.dtype,
            device=ctx.device,
            **limits,
        )
        self.register_buffer(name, value)
        return value

    def _init_weight(self, shape: tuple[int, ...], ctx: BuildContext) -> torch.nn.Parameter:
        weight = torch.zeros(shape, dtype=torch.float64)
        if self.init_std > 0:
            weight.normal_(0.0, self.init_std, generator=ctx.generator)
        return torch.nn.Parameter(weight.to(ctx.device, ctx.dtype), requires_grad=False)

    # -- run-time helpers -------------------------------------------------------------
    def _read_inputs(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        """Shift ``x_cur`` into ``x_prev`` and write the new input vector into ``x_cur``."""
        # swap the two storages (no copy); through _buffers, as nn.Module's
        # attribute machinery costs microseconds per access in this hot path
        b = self._buffers
        b["x_prev"], b["x_cur"] = b["x_cur"], b["x_prev"]
        x = b["x_cur"]
        start = 0
        for value in inputs:
            flat = value.reshape(value.shape[0], -1)
            stop = start + flat.shape[1]
            # (detached: an input that requires grad must not pull the caches, and through
            # them the weights, into autograd: the rules are local, never backpropagated)
            x[:, start:stop] = flat.detach()  # casts discrete outputs to float
            start = stop
        self._check_input_width(start)
        return x

    def _check_input_width(self, width: int) -> None:
        """Raise unless the inputs hold ``in_features`` values per replica (a wrong width
        would leave the bias, or the last step's entries, in the input vector)."""
        if width != self.in_features:
            raise ValueError(
                f"node '{self.node_name}' ({type(self).__name__}): its inputs hold {width} "
                f"values per replica, but it was built for {self.in_features}"
            )

    def _input_vector(self, inputs: Sequence[torch.Tensor]) -> torch.Tensor:
        """A new input vector ``[B, D]`` (bias included) for ``inputs``, caches untouched.

        For :meth:`act_final` and greedy ``act`` (rare or evaluation-only
        calls: the allocation does not matter there).
        """
        ref = self._buffers["x_cur"]
        parts = [value.reshape(value.shape[0], -1).to(ref.dtype) for value in inputs]
        if self.bias:
            parts.append(torch.ones(ref.shape[0], 1, device=ref.device, dtype=ref.dtype))
        x = torch.cat(parts, 1)
        if x.shape != ref.shape:
            raise ValueError(
                f"node '{self.node_name}': inputs give {x.shape[1] - int(self.bias)} features for "
                f"{x.shape[0]} replicas; expected {self.in_features} for {ref.shape[0]}"
            )
        return x

    @staticmethod
    def _episode_flags(terminated, truncated, mask) -> tuple:
        """learn's ``[B]`` flags as bool tensors (``None`` stays ``None``): a number counts
        as set where it is nonzero. The rules negate them, and ``~`` of an integer tensor
        is bitwise (``~1 == -2``), so no rule may see one."""
        return tuple(
            f if f is None or f.dtype is torch.bool else f != 0
            for f in (terminated, truncated, mask)
        )

    def _take_final(self, key: str, truncated: torch.Tensor | None) -> torch.Tensor | None:
        """The bootstrap values :meth:`act_final` cached under ``key``, for this ``learn``.

        ``None`` when no replica is truncated. Raises when some replica is
        truncated but ``act_final`` gave no values (the bootstrap would be lost).
        """
        state = self.__dict__  # (past nn.Module.__getattr__: learn is the hot path)
        final = state.get(key)
        if final is not None:
            state[key] = None  # consumed by this learn, whatever it does
        if truncated is None or final is not None:
            return final if truncated is not None else None
        if bool(truncated.any()):
            rows = truncated.nonzero().flatten().tolist()
            raise RuntimeError(
                f"node '{self.node_name}' ({type(self).__name__}): replicas {rows} were "
                "truncated, but act_final() gave no values at their final inputs to bootstrap "
                "from; call act_final (CoagentNetwork.act(obs, final_obs=...) does) before learn"
            )
        return None

    @staticmethod
    def _step_size(
        alpha: torch.Tensor, x: torch.Tensor, normalize: bool, mask: torch.Tensor | None
    ) -> torch.Tensor:
        """``alpha`` ``[B, n]``, divided by ``||x||^2`` per replica if ``normalize``, masked.

        A replica whose input vector is all zero (``bias=False``) takes no step: there is
        nothing to normalise by, and ``alpha / 1e-12`` on the traces of earlier inputs
        would throw the weights far off. (Multiplying the others by 1 is exact.)
        """
        if normalize:
            norm = x.square().sum(-1, keepdim=True)
            alpha = alpha / norm.clamp_min(1e-12) * (norm > 0)
        if mask is not None:
            alpha = alpha * mask.unsqueeze(-1)
        return alpha

    def extra_repr(self) -> str:
        return (
            f"units={self.unit_shape}, in_features={self.in_features}, bias={self.bias}, "
            f"kernel={self.kernel}"
        )
