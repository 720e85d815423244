"""The LIDAR room's task hook figures (envs/task.py), by hand."""

from __future__ import annotations

import pytest
import torch

from envs.task import straight_line_steps


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_straight_line_steps_by_hand(dtype):
    """ceil((|p - (5, 5)| - 1) / 0.398): at distance 4 from the goal's centre, 3 / 0.398 =
    7.54 -> 8 steps; on the goal's edge 0; at distance 5 (a 3-4-5 triangle), 4 / 0.398 =
    10.05 -> 11; at (1, 1), (sqrt(32) - 1) / 0.398 = 11.70 -> 12."""
    positions = torch.tensor([[5.0, 9.0], [5.0, 6.0], [9.0, 5.0], [8.0, 9.0], [1.0, 1.0]])
    steps = straight_line_steps(positions.to(dtype))
    assert steps.dtype == torch.float64
    assert steps.tolist() == [8.0, 0.0, 8.0, 11.0, 12.0]


def test_straight_line_steps_of_both_dtypes_in_turn():
    """The goal tensor kept between calls is the one of each call's dtype."""
    a = torch.tensor([[5.0, 9.0]], dtype=torch.float64)
    b = torch.tensor([[8.0, 9.0]], dtype=torch.float32)
    assert straight_line_steps(a).tolist() == [8.0]
    assert straight_line_steps(b).tolist() == [11.0]
    assert straight_line_steps(a).tolist() == [8.0]
