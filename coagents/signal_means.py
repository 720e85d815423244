"""Per-trial mean ``|delta|`` of learning signals: the trainer's ``td_abs`` statistic per step.

The definition, in torch: for each signal ``delta`` (``[B]`` or ``[B, ...]``,
one row per trial), the mean of ``|delta|`` over the trial's values,
computed in float64 (each float32 value widens exactly; the sum and the
division round in float64). A fused network's ``act_learn(...,
signal_means=True)`` makes the same table in C, from each trial's TD errors
while they are still in cache (``copy_out``, coagents/native/network.c): its
sum has a fixed order of its own, so the two agree to float64 rounding
(about 1e-16 relative), not bit for bit; tests/test_signal_means.py holds
both to hand-computed values.
"""

from __future__ import annotations

import torch


def signal_means(signals: dict[str, torch.Tensor], batch: int) -> torch.Tensor:
    """float64 ``[len(signals), batch]``: row ``i`` the per-trial mean ``|delta|`` of the
    ``i``-th signal (in the dict's order), on the signals' device (the CPU for none)."""
    if not signals:
        return torch.zeros((0, batch), dtype=torch.float64)
    rows = [
        delta.reshape(batch, -1).abs().mean(-1, dtype=torch.float64) for delta in signals.values()
    ]
    device = rows[0].device
    return torch.stack([row.to(device) for row in rows])
