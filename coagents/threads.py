"""torch's intra-op threads, lowered for a block of work.

Small tensor operations (the copies a fused ``act`` or ``learn`` hands back,
the trainer's per-step bookkeeping; ``act_learn`` makes its copies in C)
gain nothing from more than one of torch's threads and can lose much: a
parallel region wakes torch's OpenMP threads, which then spin-wait on the
very cores that the native kernels' pool (:mod:`coagents.native`) runs on,
and on a busy machine on cores that other processes hold. At 128 trials of
the paper network on 2 cores, copying the features' TD errors
``[128, 1000]`` on torch's 2 threads after each fused step held the whole
step to 32,860 trial-steps/s; on one thread it ran at 58,871 (``python -m
coagents.bench --trials 128 --skip busy,train,loop --threads 2``;
docs/native.md, "Threads").
"""

from __future__ import annotations

import torch


class TorchThreads:
    """``with TorchThreads(limit):`` torch's intra-op threads at most ``limit`` for the
    block (``None``: left alone); restored after it. Costs about 0.2 us."""

    __slots__ = ("limit", "saved")

    def __init__(self, limit: int | None) -> None:
        self.limit, self.saved = limit, None

    def __enter__(self) -> None:
        if self.limit is not None:
            current = torch.get_num_threads()
            if current > self.limit:
                self.saved = current
                torch.set_num_threads(self.limit)

    def __exit__(self, *exc) -> None:
        if self.saved is not None:
            torch.set_num_threads(self.saved)
            self.saved = None
