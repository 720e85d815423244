"""Movement speeds: the paper's averages for random patterns and its maximum 3.98.

Reference values. The paper reports 0.78 (original) and 1.02 (modified) for
random actuator settings; the project notes 0.787 and 1.03. Our own estimate
of the noise-free mean, from 10^7 uniformly random patterns, is
0.78505 +- 0.00013 (original) and 1.03303 +- 0.00017 (modified) (one
standard error); see docs/envs.md for why the notes' 0.787 sits 0.002 higher
(it matches the speed *with* per-actuator noise, 0.7879).

Each test draws ``n`` patterns, computes the sample standard error ``SE`` and
accepts a difference of up to 4 SE (plus the rounding of the reference),
so a correct implementation fails with probability ~6e-5 while a wrong speed,
rule or direction table shifts the mean by far more.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from envs import BatchedLidarRoom, LidarRoomEnv
from envs.dynamics import ACTUATOR_DIRECTIONS

N_SAMPLES = 2**16
# (modified, notes' value and its rounding, our 10^7-sample mean and its SE)
REFERENCES = [(False, 0.787, 0.0005, 0.78505, 0.00013), (True, 1.03, 0.005, 1.03303, 0.00017)]


def random_speeds(env, seed: int) -> np.ndarray:
    patterns = np.random.default_rng(seed).random((N_SAMPLES, 50)) < 0.5
    velocity = env.action_velocity(patterns)
    if isinstance(velocity, torch.Tensor):
        velocity = velocity.cpu().numpy()
    return np.linalg.norm(velocity, axis=-1)


@pytest.mark.parametrize(("modified", "notes", "notes_rounding", "ours", "ours_se"), REFERENCES)
@pytest.mark.parametrize("kind", ["single", "batched"])
def test_mean_speed_of_random_patterns(kind, modified, notes, notes_rounding, ours, ours_se):
    env = (
        LidarRoomEnv(modified=modified)
        if kind == "single"
        else BatchedLidarRoom(1, modified=modified)
    )
    speeds = random_speeds(env, seed=2011)
    mean = speeds.mean()
    se = speeds.std(ddof=1) / math.sqrt(N_SAMPLES)
    assert 0.001 < se < 0.003  # the sample is as large as intended
    assert abs(mean - notes) <= 4 * se + notes_rounding
    assert abs(mean - ours) <= 4 * math.hypot(se, ours_se)
    # and the paper's two-digit figures (0.78, 1.02) to within 0.02
    assert abs(mean - (1.02 if modified else 0.78)) < 0.02


def _max_weight_ring_independent_set(weights: np.ndarray) -> np.ndarray:
    """Max total weight of a set of ring positions with no two neighbours; ``weights [A, 50]``."""

    def path_best(w: np.ndarray) -> np.ndarray:  # no-two-adjacent on a path, [A, L]
        take, skip = np.zeros(len(w)), np.zeros(len(w))
        for j in range(w.shape[1]):
            take, skip = skip + w[:, j], np.maximum(take, skip)
        return np.maximum(take, skip)

    without_0 = path_best(weights[:, 1:])
    with_0 = weights[:, 0] + path_best(weights[:, 2:-1])  # 0 taken: 1 and 49 excluded
    return np.maximum(without_0, with_0)


@pytest.mark.parametrize("modified", [False, True])
def test_3_98_is_the_maximum_speed(modified):
    # |v_S| = max over unit d of v_S . d, so max_S |v_S| = max_d max_S sum_{j in S} w_j(d)
    # with w_j(d) = max(0, speed * u_j . d) over the sets S the task allows
    # (any set; in the modified task the acting sets are the ring-independent
    # ones). A grid of directions 0.05 degrees apart bounds the maximum to
    # within a factor cos(0.025 deg) ~ 1 - 1e-7.
    speed = 0.5 if modified else 0.25
    angles = np.linspace(0, 2 * math.pi, 7200, endpoint=False)
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    weights = np.maximum(0.0, speed * d @ ACTUATOR_DIRECTIONS.T)  # [A, 50]
    if modified:
        best = _max_weight_ring_independent_set(weights).max()
    else:
        best = weights.sum(axis=1).max()
    best_pattern = np.zeros(50, dtype=bool)
    best_pattern[0 : 25 : 2 if modified else 1] = True
    reached = np.linalg.norm(LidarRoomEnv(modified=modified).action_velocity(best_pattern))
    assert reached == pytest.approx(3.98, abs=0.01)
    assert reached == pytest.approx(best, rel=1e-6)
    assert best / math.cos(math.radians(0.025)) < 3.99


def test_max_speed_dynamic_programme_on_a_small_case():
    # the ring recurrence on a ring of 50 with a few nonzero weights
    w = np.zeros((1, 50))
    w[0, [0, 1, 49]] = [3.0, 2.0, 2.0]  # 0 conflicts with both 1 and 49: best is 1 + 49 = 4
    assert _max_weight_ring_independent_set(w)[0] == 4.0
    w[0, 0] = 5.0  # now 0 alone (5) beats 1 + 49 (4)
    assert _max_weight_ring_independent_set(w)[0] == 5.0
    w[0, 25] = 1.0  # independent of all: adds
    assert _max_weight_ring_independent_set(w)[0] == 6.0
