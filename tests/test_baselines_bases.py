"""The fixed bases the baselines use (coagents/bases.py), and how the baselines build them."""

from __future__ import annotations

import math

import pytest
import torch
from gymnasium import spaces

from coagents.baselines.policy import make_basis, parse_basis
from coagents.bases import Basis, n_terms

LIDAR = spaces.Box(0.0, math.sqrt(200.0), (20,))


def test_fourier_test_vector_from_the_reference_code():
    basis = Basis("fourier", [0.0, 0.0], [1.0, 1.0], order=1, coupled=True)
    out = basis(torch.tensor([0.2, 0.7], dtype=torch.float64))
    expected = torch.tensor([1.0, -0.58778525, 0.80901699, -0.95105652], dtype=torch.float64)
    torch.testing.assert_close(out, expected, atol=1e-8, rtol=0)


@pytest.mark.parametrize("kind", ["fourier", "polynomial"])
@pytest.mark.parametrize("d", [1, 2, 20])
@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_uncoupled_bases_have_d_n_plus_one_terms(kind, d, order):
    basis = Basis(kind, [0.0] * d, [1.0] * d, order=order)
    assert basis.n_features == d * order + 1 == n_terms(kind, d, order)
    assert basis(torch.rand(5, d, dtype=torch.float64)).shape == (5, d * order + 1)


def test_uncoupled_values_hand_computed():
    x = torch.tensor([[0.5, 0.2]], dtype=torch.float64)
    fourier = Basis("fourier", [0.0, 0.0], [1.0, 1.0], order=2)
    c = math.cos
    expected = [1.0, c(math.pi * 0.5), c(2 * math.pi * 0.5), c(math.pi * 0.2), c(2 * math.pi * 0.2)]
    torch.testing.assert_close(fourier(x)[0], torch.tensor(expected, dtype=torch.float64))
    poly = Basis("polynomial", [0.0, 0.0], [1.0, 1.0], order=2)
    torch.testing.assert_close(
        poly(x)[0], torch.tensor([1.0, 0.5, 0.25, 0.2, 0.04], dtype=torch.float64)
    )
    assert fourier.step_size_scale().tolist() == pytest.approx([1.0, 1.0, 0.5, 1.0, 0.5])


def test_inputs_are_scaled_by_the_bounds_then_clipped_by_default():
    basis = Basis("identity", [0.0, -1.0], [2.0, 1.0], constant=True)
    x = torch.tensor([[1.0, 0.0], [3.0, -5.0], [-1.0, 2.0]], dtype=torch.float64)
    expected = torch.tensor(
        [[1.0, 0.5, 0.5], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]], dtype=torch.float64
    )
    torch.testing.assert_close(basis(x), expected)


def test_out_of_bounds_raise_names_the_value_and_bounds():
    basis = Basis("fourier", [0.0], [1.0], order=1, out_of_bounds="raise")
    basis(torch.tensor([[0.0], [1.0]], dtype=torch.float64))  # the bounds themselves are fine
    with pytest.raises(ValueError, match=r"1\.5.*outside.*\[0, 1\]"):
        basis(torch.tensor([[0.5], [1.5]], dtype=torch.float64))


def test_baseline_bases_over_the_lidar_room():
    identity = make_basis("identity", 1, LIDAR)
    assert identity.n_features == 21  # 20 readings + bias
    x = torch.full((1, 20), math.sqrt(200.0) / 2)
    phi = identity.to("cpu", torch.float32)(x)
    assert phi[0, 0] == 1.0 and torch.allclose(phi[0, 1:], torch.full((20,), 0.5))
    assert make_basis("fourier", 3, LIDAR).n_features == 61
    assert make_basis("polynomial", 2, LIDAR).n_features == 41
    assert make_basis("fourier", 0, LIDAR).n_features == 1


def test_basis_spec_parsing_and_errors():
    assert parse_basis("fourier:3", 1) == ("fourier", 3)
    assert parse_basis("polynomial", 2) == ("polynomial", 2)
    assert parse_basis("identity", 1) == ("identity", 1)
    for bad in ("fourrier", "fourier:x", "fourier:-1"):
        with pytest.raises(ValueError, match="basis"):
            parse_basis(bad, 1)
    unbounded = spaces.Box(-math.inf, math.inf, (2,))
    with pytest.raises(ValueError, match="obs_low"):
        make_basis("identity", 1, unbounded)
    assert make_basis("identity", 1, unbounded, [-1.0, -2.0], [1.0, 2.0]).n_features == 3


def test_bounds_of_another_length_are_refused_by_name():
    space = spaces.Box(-math.inf, math.inf, (4,))
    with pytest.raises(ValueError, match=r"obs_low must be one number or 4 .* got 3"):
        make_basis("fourier", 1, space, obs_low=[0.0, 0.0, 0.0], obs_high=[1.0] * 4)
    with pytest.raises(ValueError, match=r"obs_high must be one number or 4 .* got 2"):
        make_basis("fourier", 1, space, obs_low=-1.0, obs_high=[1.0, 2.0])
    basis = make_basis("identity", 1, space, obs_low=-1.0, obs_high=[1.0, 2.0, 3.0, 4.0])
    torch.testing.assert_close(
        basis(torch.tensor([[0.0, 0.5, 1.0, 1.5]], dtype=torch.float64)).double()[0, -4:],
        torch.tensor([0.5, 0.5, 0.5, 0.5], dtype=torch.float64),
    )
