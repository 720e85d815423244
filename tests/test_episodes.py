"""EpisodeStats' per-step accumulators: the values, bit for bit, of the plain formulas.

``add_signals`` and ``add`` run on every training step, into buffers kept
from step to step; these tests hold them to the formulas they replace
(``delta.abs().mean(-1, dtype=float64) * live`` and ``reward * live``, added to
float64 totals) exactly, and to hand-computed values.
"""

from __future__ import annotations

import math

import pytest
import torch

from coagents.episodes import EpisodeStats, finite_sum
from coagents.task import TaskSpec


def _stats(batch: int) -> EpisodeStats:
    return EpisodeStats(batch, torch.device("cpu"), TaskSpec(hook=None, name="plain", goal=False))


def test_mean_abs_signals_by_hand():
    stats = _stats(2)
    live_f = torch.tensor([1.0, 0.0], dtype=torch.float64)
    total = stats.add_signals(
        {"features": torch.tensor([[1.0, -3.0], [2.0, 2.0]]), "critic": torch.tensor([-0.5, 4.0])},
        live_f,
    )
    assert stats.td["features"].tolist() == [2.0, 0.0]  # the frozen copy adds nothing
    assert stats.td["critic"].tolist() == [0.5, 0.0]
    assert stats.td["features"].dtype == torch.float64
    assert float(total) == 2.0 + 2.0 + 0.5 + 4.0  # every copy: the divergence guard's input


def test_signals_match_the_plain_formula_bit_for_bit():
    """Several steps, a changing live mask, mixed dtypes and a set of signals that
    changes (an APCA-paused node returns none): the float64 totals are those of
    ``td += delta.abs().mean(-1, dtype=float64) * live``, exactly (the mean in float64:
    a float32 mean, widened after, differs in the last bits of most rows)."""
    B = 7
    gen = torch.Generator().manual_seed(5)
    stats, reference = _stats(B), {}
    for step in range(6):
        live = torch.rand(B, generator=gen) > 0.3
        signals = {
            "features": torch.randn(B, 1000, generator=gen) * 10.0 ** (step - 3),
            "agent": torch.randn(B, generator=gen),
            "critic": torch.randn(B, 1, generator=gen),  # (one value per copy, as [B, 1])
            "primitives": torch.randn(B, 10, 50, generator=gen),
        }
        if step % 3 == 2:
            del signals["agent"]  # paused this step
        if step >= 4:
            signals["nac"] = torch.randn(B, 3, generator=gen, dtype=torch.float64)
        total = stats.add_signals(signals, live.double())
        expected_total = 0.0
        for name, delta in signals.items():
            per_trial = delta.abs().reshape(B, -1).mean(-1, dtype=torch.float64)
            reference[name] = reference.get(name, torch.zeros(B, dtype=torch.float64))
            reference[name] += per_trial * live
            expected_total += float(per_trial.sum())
        assert math.isclose(float(total), expected_total, rel_tol=1e-12)
    assert set(stats.td) == set(reference)
    for name in reference:
        assert torch.equal(stats.td[name], reference[name]), name


def test_a_non_finite_signal_makes_the_total_non_finite():
    stats = _stats(3)
    live_f = torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64)
    delta = torch.zeros(3, 4)
    assert finite_sum(stats.add_signals({"x": delta}, live_f))
    delta[2, 1] = float("nan")  # (in a frozen copy too: the learner itself diverged)
    assert not finite_sum(stats.add_signals({"x": delta}, live_f))
    delta[2, 1] = float("inf")
    assert not finite_sum(stats.add_signals({"x": delta}, live_f))
    assert finite_sum(stats.add_signals({}, live_f))


def test_returns_match_the_plain_formula_bit_for_bit():
    B = 5
    gen = torch.Generator().manual_seed(2)
    stats, reference = _stats(B), torch.zeros(B, dtype=torch.float64)
    for _ in range(20):
        live = torch.rand(B, generator=gen) > 0.4
        reward = torch.randn(B, generator=gen) * 1e3
        stats.add(reward, {}, live, live.double())
        reference += reward * live
    assert torch.equal(stats.returns, reference)
    assert stats.returns.dtype == torch.float64


def test_signal_totals_survive_a_saved_state_and_cleared_copies():
    """The totals are rows of one tensor kept by add_signals; a loaded state (new
    tensors) and cleared copies (in place) carry on exactly."""
    B = 4
    gen = torch.Generator().manual_seed(9)
    stats, reference = _stats(B), {}
    live_f = torch.ones(B, dtype=torch.float64)
    for step in range(5):
        signals = {"features": torch.randn(B, 30, generator=gen), "critic": torch.randn(B)}
        stats.add_signals(signals, live_f)
        for name, delta in signals.items():
            per_trial = delta.abs().reshape(B, -1).mean(-1, dtype=torch.float64)
            reference[name] = reference.get(name, torch.zeros(B, dtype=torch.float64)) + per_trial
        if step == 1:
            saved = {k: v.clone() for k, v in stats.state_dict()["td"].items()}
            restored = _stats(B)
            restored.load_state_dict({**stats.state_dict(), "td": saved})
            stats = restored
        if step == 3:
            ended = torch.tensor([True, False, True, False])
            stats.clear(ended)
            for name in reference:
                reference[name] = reference[name] * ~ended
    for name in reference:
        assert torch.equal(stats.td[name], reference[name]), name
    assert stats.td["critic"].tolist() != [0.0] * B


def test_a_learners_table_of_means_is_added_as_given_and_checked():
    """``means`` (a fused network's table, made in C) is what the totals get, not the
    signals' own means; a table of another shape or dtype is refused by name."""
    stats = _stats(2)
    signals = {"features": torch.tensor([[1.0, -3.0], [2.0, 2.0]]), "critic": torch.zeros(2)}
    table = torch.tensor([[0.25, 8.0], [1.5, 3.0]], dtype=torch.float64)
    total = stats.add_signals(signals, torch.tensor([1.0, 0.0], dtype=torch.float64), table)
    assert stats.td["features"].tolist() == [0.25, 0.0]
    assert stats.td["critic"].tolist() == [1.5, 0.0]
    assert float(total) == 0.25 + 8.0 + 1.5 + 3.0
    stats.add_signals(signals, torch.ones(2, dtype=torch.float64))  # (then its own means)
    assert stats.td["features"].tolist() == [2.25, 2.0]
    for bad in (table[:1], table.float()):
        with pytest.raises(ValueError, match=r"table of signal means must be float64 \[2, 2\]"):
            _stats(2).add_signals(signals, torch.ones(2, dtype=torch.float64), bad)


def test_names_alone_need_the_learners_table():
    stats = _stats(2)
    table = torch.tensor([[0.5, 1.0]], dtype=torch.float64)
    total = stats.add_signals(("critic",), torch.ones(2, dtype=torch.float64), table)
    assert stats.td["critic"].tolist() == [0.5, 1.0] and float(total) == 1.5
    with pytest.raises(TypeError, match=r"got the names \['critic'\] without the table"):
        _stats(2).add_signals(("critic",), torch.ones(2, dtype=torch.float64))


def test_every_calls_table_is_checked_not_only_the_first():
    """A table of the wrong shape is refused after good ones too (one row short would
    otherwise broadcast into every total), and the totals stay those of the good ones."""
    stats = _stats(2)
    ones = torch.ones(2, dtype=torch.float64)
    table = torch.tensor([[0.25, 8.0], [1.5, 3.0]], dtype=torch.float64)
    stats.add_signals(("features", "critic"), ones, table)
    with pytest.raises(ValueError, match=r"table of signal means must be float64 \[2, 2\]"):
        stats.add_signals(("features", "critic"), ones, table[:1])
    assert stats.td["features"].tolist() == [0.25, 8.0]
    assert stats.td["critic"].tolist() == [1.5, 3.0]


def test_a_table_of_another_batch_is_refused_even_where_it_would_broadcast():
    """A [2, 1] table for two copies is not one mean per copy: refused by name, not
    broadcast over the copies."""
    column = torch.tensor([[0.5], [2.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"table of signal means must be float64 \[2, 2\]"):
        _stats(2).add_signals(("features", "critic"), torch.ones(2, dtype=torch.float64), column)


def test_a_signal_whose_dtype_changes_is_read_in_its_new_dtype():
    """The same names and shapes, float32 then float64: the second step's values are read
    as float64. 1 + 2^-40 is exact in float64 (the mean of three of them is itself) and
    is 1.0 in float32."""
    stats = _stats(2)
    ones = torch.ones(2, dtype=torch.float64)
    stats.add_signals({"features": torch.tensor([[1.0, -3.0, 2.0], [0.0, 0.0, 3.0]])}, ones)
    x = 1.0 + 2.0**-40
    total = stats.add_signals(
        {"features": torch.tensor([[x, -x, x], [4.0, 4.0, -4.0]], dtype=torch.float64)}, ones
    )
    assert stats.td["features"].tolist() == [2.0 + x, 1.0 + 4.0]
    assert float(total) == x + 4.0


def test_a_table_of_another_dtype_is_refused_on_a_later_call_too():
    """The table's dtype is checked on every call, as on the first: a float32 table after
    a float64 one is refused, not added widened (0.1 would come in as 0.10000000149)."""
    stats = _stats(2)
    ones = torch.ones(2, dtype=torch.float64)
    stats.add_signals(("critic",), ones, torch.tensor([[0.5, 1.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"must be float64 \[1, 2\].*got torch.float32"):
        stats.add_signals(("critic",), ones, torch.tensor([[0.1, 1.0]]))
    assert stats.td["critic"].tolist() == [0.5, 1.0]
