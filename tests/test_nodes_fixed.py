"""Hand-computed checks of the non-learning pieces: bases, fixed nodes, hyperparameter
draws and space specs (each test's docstring names the documented rule it holds)."""

from __future__ import annotations

import math

import pytest
import torch
from gymnasium import spaces

from coagents.bases import Basis
from coagents.hyper import Choice, Fixed, LogUniform, Uniform, sample_hyper
from coagents.node import BuildContext, OutputSpec
from coagents.nodes.basis import BasisNode
from coagents.nodes.concat import Concat
from coagents.nodes.multiplexer import Multiplexer
from coagents.nodes.one_hot import OneHot
from coagents.nodes.random_features import RandomFeatures
from coagents.spaces import ActionBoundsWarning, check_action_space, spec_from_space

F64 = torch.float64


def _ctx(batch_size: int = 1, seed: int = 0, dtype=F64) -> BuildContext:
    generator = torch.Generator().manual_seed(seed)
    return BuildContext(batch_size, torch.device("cpu"), dtype, generator, "n")


def _real(*bounds: tuple[float, float]) -> OutputSpec:
    low = torch.tensor([b[0] for b in bounds], dtype=F64)
    high = torch.tensor([b[1] for b in bounds], dtype=F64)
    return OutputSpec((len(bounds),), low=low, high=high)


# --- coagents/bases.py -------------------------------------------------------------------


def test_fourier_step_size_scale_is_one_over_the_euclidean_norm():
    """alpha_i = alpha / ||c_i|| (Euclidean norm; 1 for c = 0), coupled order 1 in 2 inputs:
    c = (0,0), (0,1), (1,0), (1,1) -> 1, 1, 1, 1/sqrt(2)."""
    basis = Basis("fourier", [0.0, 0.0], [1.0, 1.0], order=1, coupled=True)
    expected = [1.0, 1.0, 1.0, 1 / math.sqrt(2.0)]
    assert basis.step_size_scale().tolist() == pytest.approx(expected)


def test_raise_mode_scales_by_the_span_not_the_upper_bound():
    """out_of_bounds="raise" scales x in [low, high] to (x - low) / (high - low) too."""
    basis = Basis("identity", [2.0], [4.0], out_of_bounds="raise")
    torch.testing.assert_close(
        basis(torch.tensor([[3.0], [4.0]], dtype=F64)), torch.tensor([[0.5], [1.0]], dtype=F64)
    )


def test_moved_basis_keeps_scaling_by_its_bounds():
    """After Basis.to(device, dtype) inputs are still scaled by [low, high] to [0, 1]."""
    basis = Basis("identity", [1.0], [3.0]).to(torch.device("cpu"), torch.float32)
    out = basis(torch.tensor([[2.0], [3.0]], dtype=torch.float32))
    torch.testing.assert_close(out, torch.tensor([[0.5], [1.0]]))


# --- coagents/nodes/basis.py ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "bounds"),
    [("fourier", (-1.0, 1.0)), ("polynomial", (0.0, 1.0)), ("identity", (0.0, 1.0))],
)
def test_basis_node_declares_the_range_of_its_features(kind, bounds):
    """A Fourier feature cos(.) lies in [-1, 1]; polynomial and identity features of inputs
    scaled to [0, 1] lie in [0, 1]: the output spec declares exactly that."""
    node = BasisNode(kind, order=2)
    out = node.build([_real((0.0, 1.0), (0.0, 1.0))], _ctx())
    assert out.low.tolist() == [bounds[0]] * out.features
    assert out.high.tolist() == [bounds[1]] * out.features


def test_basis_node_low_high_override_the_input_bounds():
    """Explicit low/high replace the input spec's bounds: x = 3 in [2, 4] scales to 0.5,
    x = 4 to 1 (with the input's own bounds [0, 10] it would be 0.3 and 0.4)."""
    node = BasisNode("identity", low=2.0, high=4.0)
    node.build([_real((0.0, 10.0))], _ctx(batch_size=2))
    out = node.act(torch.tensor([[3.0], [4.0]], dtype=F64))
    torch.testing.assert_close(out, torch.tensor([[0.5], [1.0]], dtype=F64))


# --- coagents/nodes/concat.py ------------------------------------------------------------


def test_concat_keeps_input_order_in_values_and_bounds():
    """Concat flattens its inputs and joins them in wiring order, bounds likewise."""
    node = Concat()
    out = node.build([_real((0.0, 1.0), (0.0, 2.0)), _real((5.0, 6.0))], _ctx(batch_size=1))
    assert out.low.tolist() == [0.0, 0.0, 5.0] and out.high.tolist() == [1.0, 2.0, 6.0]
    a, b = torch.tensor([[0.1, 0.2]], dtype=F64), torch.tensor([[5.5]], dtype=F64)
    assert node.act(a, b).tolist() == [[0.1, 0.2, 5.5]]


# --- coagents/nodes/multiplexer.py -------------------------------------------------------


def _mux(grouped: bool, gate_credit: bool = True):
    node = Multiplexer(gate_credit=gate_credit)
    selector = OutputSpec((1,), n_actions=3)
    sources = [OutputSpec((3, 2))] if grouped else [OutputSpec((2,))] * 3
    node.build([selector, *sources], _ctx(batch_size=2))
    return node, sources


def _sources(grouped: bool):
    # replica b, source g, unit u holds 100 b + 10 g + u
    x = torch.tensor(
        [[[100.0 * b + 10 * g + u for u in range(2)] for g in range(3)] for b in range(2)]
    )
    return (x,) if grouped else tuple(x[:, g] for g in range(3))


@pytest.mark.parametrize("grouped", [False, True])
def test_multiplexer_passes_the_selected_source(grouped):
    """Replica b's output is source selector[b]'s output (in act and in act_final)."""
    node, _ = _mux(grouped)
    selector = torch.tensor([[2], [0]])
    expected = [[20.0, 21.0], [100.0, 101.0]]
    assert node.act(selector, *_sources(grouped)).tolist() == expected
    assert node.act_final(selector, *_sources(grouped)).tolist() == expected


@pytest.mark.parametrize("grouped", [False, True])
def test_multiplexer_masks_gate_the_source_selected_at_the_previous_act(grouped):
    """source_masks marks, per replica, the units of the source selected at the previous
    training act (the step learn updates from); greedy (eval) acts record nothing."""
    node, specs = _mux(grouped)
    first, second = torch.tensor([[1], [2]]), torch.tensor([[0], [1]])
    node.act(first, *_sources(grouped))
    node.eval()
    node.act(torch.tensor([[2], [2]]), *_sources(grouped))  # greedy: not recorded
    node.train()
    node.act(second, *_sources(grouped))
    masks = node.source_masks(specs)
    if grouped:
        (mask,) = masks
        assert mask.shape == (2, 3, 2)
        units = mask
    else:
        assert [m.shape for m in masks] == [(2, 2)] * 3
        units = torch.stack(masks, dim=1)
    per_group = units.all(-1)
    assert torch.equal(per_group, units.any(-1))  # a source's units are selected together
    assert per_group.tolist() == [[False, True, False], [False, False, True]]


def test_multiplexer_without_credit_gating_returns_no_masks():
    """gate_credit=False: every unit learns from every step, so no masks."""
    node, specs = _mux(False, gate_credit=False)
    node.act(torch.tensor([[1], [2]]), *_sources(False))
    assert node.source_masks(specs) is None


# --- coagents/nodes/one_hot.py -----------------------------------------------------------


def test_one_hot_sets_output_i_n_plus_v():
    """Entry i with value v sets output i n + v: [2, 0] over 3 values -> 001 100."""
    node = OneHot()
    node.build([OutputSpec((2,), n_actions=3)], _ctx(batch_size=2))
    out = node.act(torch.tensor([[2, 0], [1, 1]]))
    assert out.tolist() == [[0, 0, 1, 1, 0, 0], [0, 1, 0, 0, 1, 0]]
    for bad in (3, -1):
        with pytest.raises(ValueError, match=r"\[0, 3\)"):
            node.act(torch.tensor([[0, bad], [0, 0]]))


# --- coagents/nodes/random_features.py ---------------------------------------------------


def test_coins_are_fair_and_greedy_coins_are_zero():
    """A coin is 1 when its uniform draw is below 1/2; greedy coins output 0."""
    node = RandomFeatures(4, kind="coin")
    node.build([_real((0.0, 1.0))], _ctx(batch_size=1))
    assert node.stochastic and not RandomFeatures(4).stochastic
    noise = torch.tensor([[0.4, 0.6, 0.49, 0.51]])
    assert node.act(torch.zeros(1, 1), noise=noise).tolist() == [[1, 0, 1, 0]]
    node.eval()
    assert node.act(torch.zeros(1, 1)).tolist() == [[0, 0, 0, 0]]


def test_hyperplanes_threshold_w_dot_input_plus_bias_per_replica():
    """f_i(x) = 1[w_i . (x, 1) > 0], with w drawn separately for each replica."""
    node = RandomFeatures(64, kind="hyperplane")
    node.build([_real((0.0, 1.0), (0.0, 1.0))], _ctx(batch_size=2))
    w = node.weight
    assert w.shape == (2, 64, 3) and not torch.equal(w[0], w[1])
    x = torch.tensor([[0.3, -0.7], [0.0, 0.0]], dtype=F64)
    expected = torch.stack([(w[0, :, :2] @ x[0] + w[0, :, 2]) > 0, w[1, :, 2] > 0]).long()
    assert torch.equal(node.act(x), expected)


# --- coagents/hyper.py ---------------------------------------------------------------------


def test_loguniform_draws_are_uniform_in_the_log():
    """LogUniform(1e-3, 1e-1): log10 of a draw is uniform on [-3, -1], so about half the
    draws lie below the geometric mean 1e-2 (a uniform draw would fall there ~9% of the time),
    and all lie in [low, high]."""
    draws = LogUniform(1e-3, 1e-1).sample((4000,), torch.Generator().manual_seed(0))
    assert draws.dtype == F64 and draws.min() >= 1e-3 and draws.max() <= 1e-1
    assert 0.45 < (draws < 1e-2).double().mean().item() < 0.55
    quarter = (draws < 10**-2.5).double().mean().item()  # log10 below -2.5: a quarter
    assert 0.21 < quarter < 0.29


def test_uniform_draws_cover_low_high_and_follow_the_seed():
    """Uniform(low, high) draws lie in [low, high] with mean (low + high) / 2; the same seed
    gives the same draws, another seed others."""
    dist = Uniform(-2.0, 6.0)
    draws = dist.sample((3, 2000), torch.Generator().manual_seed(1))
    assert draws.shape == (3, 2000) and draws.min() >= -2.0 and draws.max() <= 6.0
    assert abs(draws.mean().item() - 2.0) < 0.15
    again = dist.sample((3, 2000), torch.Generator().manual_seed(1))
    other = dist.sample((3, 2000), torch.Generator().manual_seed(2))
    assert torch.equal(draws, again) and not torch.equal(draws, other)


def test_distribution_bounds_are_smallest_and_largest_value():
    """bounds() is (smallest, largest) value a draw can take."""
    assert Uniform(0.5, 2.0).bounds() == (0.5, 2.0)
    assert LogUniform(1e-3, 1e-1).bounds() == (1e-3, 1e-1)
    assert Choice([0.9, 0.1, 0.5]).bounds() == (0.1, 0.9)
    assert Fixed(0.3).bounds() == (0.3, 0.3)


def test_distribution_parameters_are_validated():
    """Uniform needs low <= high; LogUniform needs 0 < low <= high."""
    for low, high in ((2.0, 1.0), (1.0, 0.5)):
        with pytest.raises(ValueError, match="low <= high"):
            Uniform(low, high)
    Uniform(1.0, 1.0)  # a point: allowed
    with pytest.raises(ValueError, match="0 < low"):
        LogUniform(0.0, 1.0)
    with pytest.raises(ValueError, match="0 < low"):
        LogUniform(1e-1, 1e-3)


def test_sample_hyper_checks_the_range_before_drawing():
    """The range check uses the distribution's bounds, with the stated inclusivity: a draw
    range reaching past high, or touching an exclusive end, is refused."""
    g = torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match="alpha"):
        sample_hyper(Uniform(0.5, 2.0), (2,), g, name="alpha", high=1.0)
    with pytest.raises(ValueError, match="gamma"):
        sample_hyper(1.0, (2,), g, name="gamma", low=0.0, high=1.0, high_inclusive=False)
    with pytest.raises(ValueError, match="lam"):
        sample_hyper(0.0, (2,), g, name="lam", low=0.0, low_inclusive=False)
    out = sample_hyper(1.0, (2,), g, name="gamma", low=0.0, high=1.0)  # inclusive: fine
    assert out.tolist() == [1.0, 1.0]


def test_sample_hyper_refuses_a_bool():
    """A bool is not a number here (True would silently become 1.0)."""
    with pytest.raises(TypeError, match="bool"):
        sample_hyper(True, (1,), None, name="alpha")


# --- coagents/spaces.py --------------------------------------------------------------------


def test_discrete_spec_has_n_values_whatever_the_start():
    """Discrete(n, start) gives a discrete spec of shape (1,) with values in [0, n)."""
    spec = spec_from_space(spaces.Discrete(3, start=5))
    assert spec.shape == (1,) and spec.n_actions == 3


def test_multibinary_spec_keeps_its_shape():
    """MultiBinary(n) gives a discrete(2) spec of shape n (also for a multi-dimensional n)."""
    spec = spec_from_space(spaces.MultiBinary([2, 3]))
    assert spec.shape == (2, 3) and spec.n_actions == 2


def test_action_space_checks_refuse_mismatched_outputs():
    """Discrete(n) needs one discrete value in [0, n); Box needs a real output of its size."""
    with pytest.raises(ValueError, match="one discrete value"):
        check_action_space(OutputSpec((2,), n_actions=3), spaces.Discrete(3), "net")
    with pytest.raises(ValueError, match="real"):
        check_action_space(OutputSpec((2,), n_actions=2), spaces.Box(-1.0, 1.0, (2,)), "net")
    check_action_space(OutputSpec((1,), n_actions=3), spaces.Discrete(3), "net")
    # an unbounded real output fits a bounded Box, with a warning (its actions are clipped)
    with pytest.warns(ActionBoundsWarning, match="net: its declared bounds"):
        check_action_space(OutputSpec((2,)), spaces.Box(-1.0, 1.0, (2,)), "net")
