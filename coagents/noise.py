"""The run-time uniform draws of a network's stochastic nodes.

Every step, :meth:`CoagentNetwork.act <coagents.network.CoagentNetwork.act>`
draws the uniform noise that each stochastic node turns into its sample
(exploration, tie-breaking, Bernoulli firing), all nodes' draws in one call.

Where they come from:

- on the CPU in float32 with the native kernels available: a counter-based
  SplitMix64 stream (``uniform_fill`` in :mod:`coagents.native`), keyed by
  the network's seed. It is several times faster than torch's Mersenne
  Twister, and its position (a count of draws) is the whole state, saved with
  the network;
- otherwise (CUDA, float64, ``COAGENTS_NATIVE=0``): ``torch.rand`` with a
  ``torch.Generator`` on the device.

The two sources give different (equally valid) draws for the same seed, so a
run reproduces exactly on machines where the same source is used.
"""

from __future__ import annotations

import math

import torch

from coagents import native

_MASK = (1 << 64) - 1


def _mix(seed: int) -> int:
    """SplitMix64's finaliser: nearby seeds give unrelated stream keys."""
    z = (seed * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


class UniformNoise:
    """Uniform ``[0, 1)`` draws for a network, from ``seed``, on ``device``."""

    def __init__(self, seed: int, device: torch.device, dtype: torch.dtype) -> None:
        self.seed = int(seed)
        self.device, self.dtype = device, dtype
        cpu32 = device.type == "cpu" and dtype == torch.float32
        self.lib = native.kernels() if cpu32 else None
        self.generator = torch.Generator(device=device).manual_seed(self.seed)
        self.key = _mix(self.seed)
        self.position = 0
        self._shapes: list[tuple[int, ...]] | None = None  # of the native buffer's views

    def to(self, device: torch.device, dtype: torch.dtype) -> None:
        """Draw on ``device`` in ``dtype`` from now on (the network moved).

        The source may change with the move (see the module docs); a torch
        generator on a new device starts from the seed again, as generator
        states do not carry over between devices.
        """
        device = torch.device(device)
        if (device, dtype) == (self.device, self.dtype):
            return
        if device != self.generator.device:
            self.generator = torch.Generator(device=device).manual_seed(self.seed)
        self.device, self.dtype = device, dtype
        cpu32 = device.type == "cpu" and dtype == torch.float32
        self.lib = native.kernels() if cpu32 else None
        self._shapes = None

    @property
    def source(self) -> str:
        return "splitmix64" if self.lib is not None else "torch"

    def draw(self, shapes: list[tuple[int, ...]]) -> list[torch.Tensor]:
        """One tensor of fresh draws per shape (in one call to the source).

        On the native source the tensors are views of one buffer that the
        next call refills: use them before drawing again.
        """
        if self.lib is None:
            sizes = [math.prod(shape) for shape in shapes]
            flat = torch.rand(
                sum(sizes), generator=self.generator, device=self.device, dtype=self.dtype
            )
            return [part.view(shape) for part, shape in zip(flat.split(sizes), shapes, strict=True)]
        if shapes != self._shapes:  # (re)allocate the buffer and its views
            sizes = [math.prod(shape) for shape in shapes]
            self._flat = torch.empty(sum(sizes), dtype=self.dtype, device=self.device)
            self._views = [p.view(s) for p, s in zip(self._flat.split(sizes), shapes, strict=True)]
            self._shapes = list(shapes)
        total = self._flat.numel()
        self.lib.uniform_fill(self.key, self.position, total, self._flat.data_ptr())
        self.position += total
        return self._views

    def __getstate__(self) -> dict:
        # the native buffer and its views are made again at the next draw: pickled, the
        # views would become copies that the refill of the buffer no longer reaches
        state = dict(self.__dict__)
        for key in ("_flat", "_views"):
            state.pop(key, None)
        state["_shapes"] = None
        return state

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state(), "key": self.key, "position": self.position}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self.key, self.position = int(state["key"]), int(state["position"])
