"""The per-trial mean ``|delta|`` table (coagents.signal_means): by hand, in C, in the trainer.

The trainer's ``td_abs`` is the episode's mean of it. A fused network makes
the table in C as it copies its TD errors out (``act_learn(...,
signal_means=True)``); these tests hold the C sum to the order it documents
(eight interleaved float64 sums, combined pairwise) on values where another
order gives other bits, the table to the torch definition for the paper
network, and the trainer to the table.
"""

from __future__ import annotations

import ctypes
import inspect
import math

import pytest
import torch
from gymnasium import spaces

from coagents import native
from coagents.bench import paper_setup
from coagents.metrics import read_metrics
from coagents.native.bindings import CopyOutArgs
from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Multiplexer
from coagents.signal_means import signal_means
from coagents.trainer import DivergenceError, Trainer, TrainerSettings, _takes
from coagents.units import BernoulliActor, QLambda, TDCritic

needs_kernels = pytest.mark.skipif(
    native.kernels() is None, reason="no C compiler: the native kernels are not built"
)


def test_the_definition_by_hand():
    signals = {
        "features": torch.tensor([[1.0, -3.0], [2.0, 2.0]]),
        "critic": torch.tensor([-0.5, 4.0]),  # one value per trial, as [B]
        "agent": torch.tensor([[-1.0], [0.25]]),  # ... and as [B, 1]
        "prims": torch.tensor([[[1.0, -1.0, 3.0]], [[0.0, 0.0, -6.0]]]),
    }
    table = signal_means(signals, 2)
    assert table.dtype == torch.float64
    assert table.tolist() == [[2.0, 2.0], [0.5, 4.0], [1.0, 0.25], [5 / 3, 2.0]]
    assert signal_means({}, 3).shape == (0, 3)


def test_the_mean_is_taken_in_float64():
    """A float32 mean, widened after, is another number in most rows: the float64 mean is
    the exact mean of the float32 values to within float64 rounding."""
    g = torch.Generator().manual_seed(0)
    delta = torch.randn(6, 1000, generator=g)
    table = signal_means({"x": delta}, 6)
    for row, values in zip(table[0].tolist(), delta.tolist(), strict=True):
        exact = math.fsum(abs(v) for v in values) / len(values)
        assert math.isclose(row, exact, rel_tol=1e-15)
    assert not torch.equal(table[0], delta.abs().mean(-1).double())


def _c_means(rows: torch.Tensor) -> torch.Tensor:
    """The copy-out op (network.c) alone on float32 ``rows`` ``[B, n]``: its means ``[B]``
    (and a check that it copied the rows)."""
    lib = native.kernels()
    B, n = rows.shape
    dst = torch.empty_like(rows)
    means = torch.full((2, B), -1.0, dtype=torch.float64)  # (its row 1 the table's)
    src, out = [(ctypes.c_void_p * 1)(t.data_ptr()) for t in (rows, dst)]
    size, table_row = (ctypes.c_int64 * 1)(n * rows.element_size()), (ctypes.c_int64 * 1)(1)
    args = CopyOutArgs(n=1, src=ctypes.addressof(src), dst=ctypes.addressof(out), B=B)
    args.row, args.means_row = ctypes.addressof(size), ctypes.addressof(table_row)
    args.means = means.data_ptr()
    op = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64)
    op(lib.ops["copy_out"])(ctypes.addressof(args), None, 0, B)
    assert torch.equal(dst.view(torch.int32), rows.view(torch.int32))  # (bits: NaNs too)
    assert means[0].tolist() == [-1.0] * B  # (only its row written)
    return means[1]


def _in_documented_order(values: list[float]) -> float:
    """network.c's mean_abs in Python floats (float64): lane k sums x[k], x[k + 8], ...,
    then the tail from lane 0 on; the lanes combined pairwise; divided by n."""
    acc = [0.0] * 8
    whole = len(values) - len(values) % 8
    for j, v in enumerate(values[:whole]):
        acc[j % 8] += abs(v)
    for k, v in enumerate(values[whole:]):
        acc[k] += abs(v)
    s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
    return s / len(values)


@needs_kernels
@pytest.mark.parametrize("n", [1, 5, 8, 1000, 1003])
def test_the_c_sum_has_the_documented_order(n):
    """Values spread over 2^-30 to 2^30, where float64 sums in different orders differ:
    the C op gives the documented order's bits exactly (every build and vector path)."""
    g = torch.Generator().manual_seed(n)
    scale = torch.exp2(torch.randint(-30, 31, (4, n), generator=g).float())
    rows = (torch.randn(4, n, generator=g) * scale).float()
    expected = [_in_documented_order(r) for r in rows.tolist()]
    assert _c_means(rows).tolist() == expected
    if n >= 1000:  # (the values are such that order matters: a plain sum is another number)
        plain = [sum(abs(v) for v in r) / n for r in rows.tolist()]
        assert plain != expected


@needs_kernels
def test_the_c_mean_of_a_non_finite_row_is_not_finite():
    # (the trainer's divergence guard reads the table's sum)
    rows = torch.zeros(3, 10)
    rows[0, 3], rows[1, 9] = float("nan"), float("-inf")
    means = _c_means(rows)
    assert math.isnan(means[0]) and means[1] == math.inf and means[2] == 0.0


def _network(B: int, apca: bool = True) -> CoagentNetwork:
    nodes = {
        "lidar": Wire(BasisNode("identity", low=-1.0, high=1.0), ["obs"]),
        "f": Wire(QLambda(21, 2, init_std=1.0), ["lidar"]),  # (21: a tail after 8s)
        "critic": Wire(TDCritic(normalize_step=True), ["f"]),
        "agent": Wire(QLambda(1, 4, normalize_step=True), ["f"]),
        "prims": Wire(BernoulliActor((4, 5), state_independent=True), critic="critic"),
        "out": Wire(Multiplexer(), ["agent", "prims"]),
    }
    groups = {"k": 3, "groups": [["agent"], ["f", "prims"]]} if apca else None
    space = spaces.Box(-1.0, 1.0, (5,))
    return CoagentNetwork(nodes, "out", apca=groups, observation_space=space, batch_size=B)


@pytest.mark.parametrize("kernel", ["native", "eager"])
def test_act_learn_hands_back_the_table_of_the_signals_it_returns(kernel, monkeypatch):
    """Fused (in C) or eager (torch): the table is the definition applied to the signals
    returned, row by row in their order, through APCA's pauses (a paused node has no
    signal and no row); asking for it, with the signals or only their names, changes no
    action, signal or weight."""
    if kernel == "eager":
        monkeypatch.setattr(native, "resolve", lambda *args, **kwargs: None)
    elif native.kernels() is None:
        pytest.skip("no C compiler: the native kernels are not built")
    B = 6
    asked, plain, uncopied = _network(B), _network(B), _network(B)
    assert (asked._fused() is not None and asked._fused().both is not None) == (kernel == "native")
    g = torch.Generator().manual_seed(3)
    obs = torch.rand(B, 5, generator=g) * 2 - 1
    assert torch.equal(asked.act(obs), plain.act(obs))
    uncopied.act(obs)
    names_seen = set()
    for _ in range(20):
        obs = torch.rand(B, 5, generator=g) * 2 - 1
        reward = torch.randn(B, generator=g)
        terminated = torch.rand(B, generator=g) < 0.1
        action, signals, table = asked.act_learn(obs, reward, terminated, None, signal_means=True)
        action_plain, signals_plain = plain.act_learn(obs, reward, terminated, None)
        action_u, names, table_u = uncopied.act_learn(
            obs, reward, terminated, None, signal_means=True, copy_signals=False
        )
        assert torch.equal(action, action_plain) and torch.equal(action, action_u)
        assert list(signals) == list(signals_plain) and names == tuple(signals)
        assert all(torch.equal(signals[k], signals_plain[k]) for k in signals)
        names_seen.add(names)
        assert table.shape == (len(signals), B) and table.dtype == torch.float64
        torch.testing.assert_close(table, signal_means(signals, B), rtol=1e-15, atol=0.0)
        assert torch.equal(table_u, table)  # (without copies, the same table)
    assert len(names_seen) == 2  # (the paused turns and the others)
    for net in (asked, uncopied):
        for key, value in net.state_dict().items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(value, plain.state_dict()[key]), key


@needs_kernels
def test_the_plans_table_rows_follow_the_pauses_from_call_to_call():
    """The plan's calls with and without paused nodes, alternating: each table has the
    rows of that call's signals (a call with pauses moves the rows; the next call
    without any has every row back)."""
    B = 4
    net = _network(B, apca=False)
    plan = net._fused()
    assert plan is not None and plan.both is not None
    g = torch.Generator().manual_seed(8)
    net.act(torch.rand(B, 5, generator=g))
    for paused in [set(), {"f"}, set(), {"agent", "prims"}, {"f"}, set()]:
        obs = torch.rand(B, 5, generator=g) * 2 - 1
        reward, terminated = torch.randn(B, generator=g), torch.zeros(B, dtype=torch.bool)
        net.__dict__["_acts"] += 1  # (what the network's act_learn counts around the call)
        _, signals, table = plan.act_learn(
            obs, None, reward, terminated, None, None, paused, False, means=True
        )
        assert list(signals) == [n for n in ("critic", "f", "agent") if n not in paused]
        torch.testing.assert_close(table, signal_means(signals, B), rtol=1e-15, atol=0.0)


@needs_kernels
def test_the_paper_network_table_is_the_definition():
    """The paper network on the LIDAR room (1000 features: the C sum over a long row)."""
    env, net = paper_setup(3, "cpu")
    action = net.act(env.reset(seed=0))
    for _ in range(15):
        obs, reward, terminated, truncated, _ = env.step(action)
        action, signals, table = net.act_learn(obs, reward, terminated, None, signal_means=True)
        assert list(signals) == ["critic", "features", "agent"]
        reference = signal_means(signals, 3)
        assert torch.equal(table[[0, 2]], reference[[0, 2]])  # (one value per trial: exact)
        torch.testing.assert_close(table[1], reference[1], rtol=1e-15, atol=0.0)


def _wrapped(original, factor):
    """``act_learn`` with its table times ``factor``, or (``None``) without the
    ``signal_means`` keyword: a learner the trainer computes the means for itself."""
    if factor is None:

        def act_learn(self, *args, **kwargs):
            return original(self, *args, **kwargs)

    else:

        def act_learn(self, *args, signal_means=False, copy_signals=True, **kwargs):
            assert signal_means and not copy_signals, "the trainer asked for copies"
            action, names, table = original(
                self, *args, signal_means=True, copy_signals=False, **kwargs
            )
            assert isinstance(names, tuple)
            return action, names, table * factor

    return act_learn


def _paper_rows(run_dir, steps: int, monkeypatch, act_learn=None) -> list[dict]:
    """The metrics rows of a two-trial paper-network run cut at ``steps`` steps per trial,
    with the network class's ``act_learn`` made by ``act_learn(original)`` for the run."""
    env, net = paper_setup(2, "cpu")
    if act_learn is not None:
        monkeypatch.setattr(type(net), "act_learn", act_learn(type(net).act_learn))
    settings = TrainerSettings(episodes=2, progress=False, trial_step_cap=steps)
    try:
        Trainer(net, env, run_dir, settings, tensorboard=False).run()
    finally:
        monkeypatch.undo()
    return read_metrics(run_dir)


@needs_kernels
def test_the_trainer_takes_td_abs_from_the_networks_table(tmp_path, monkeypatch):
    """The trainer asks a network for the table and adds it as it is: a table doubled in
    act_learn doubles every td_abs column; a learner without the keyword gets the same
    td_abs from the trainer's own computation (to float64 rounding)."""
    rows = {
        name: _paper_rows(tmp_path / name, 60, monkeypatch, lambda f, k=factor: _wrapped(f, k))
        for name, factor in (("as_is", 1.0), ("doubled", 2.0), ("own", None))
    }
    keys = [k for k in rows["as_is"][0] if k.startswith("td_abs/")]
    assert sorted(keys) == ["td_abs/agent", "td_abs/critic", "td_abs/features"]
    assert len(rows["as_is"]) == 2  # (one 60-step episode per trial, cut by the cap)
    for a, b, c in zip(rows["as_is"], rows["doubled"], rows["own"], strict=True):
        assert a["steps"] == b["steps"] == c["steps"] and a["return"] == b["return"] == c["return"]
        for key in keys:
            assert a[key] > 0
            assert b[key] == pytest.approx(2 * a[key], rel=1e-15)
            assert c[key] == pytest.approx(a[key], rel=1e-14)


@needs_kernels
def test_the_divergence_guard_reads_the_table(tmp_path):
    """A fused network's non-finite TD error reaches the trainer's guard through the C
    table: the run stops at the first step, naming the node and the trial."""
    env, net = paper_setup(2, "cpu")
    with torch.no_grad():
        net.nodes["critic"].weight[1] = float("nan")
    settings = TrainerSettings(episodes=2, progress=False, trial_step_cap=60)
    message = r"node 'critic' produced a non-finite TD error at step 1 \(trials \[1\]\)"
    with pytest.raises(DivergenceError, match=message):
        Trainer(net, env, tmp_path, settings, tensorboard=False).run()


# -- rules the first tests left open (found by mutating the code) ---------------------------
@needs_kernels
def test_the_c_sums_tail_goes_to_the_lanes_from_lane_0():
    """Nine values: 2^53 then eight ones. The ninth (the tail) joins lane 0, where
    2^53 + 1 rounds to 2^53 (ties to even), and the other seven ones sum exactly:
    (2^53 + 6) / 9. In any other lane it would sum exactly, (2^53 + 8) / 9; summed left
    to right every one would round away, 2^53 / 9."""
    values = [2.0**53] + [1.0] * 8
    assert _in_documented_order(values) == (2**53 + 6) / 9
    assert _c_means(torch.tensor([values])).tolist() == [(2**53 + 6) / 9]
    assert (2**53 + 6) / 9 not in ((2**53 + 8) / 9, 2**53 / 9)


@needs_kernels
def test_the_tables_handed_back_are_the_callers_to_keep():
    """Every table the plan hands back is a tensor of its own that no later call writes:
    kept over calls with a table, without one, with pauses and without, each is still
    the definition applied to the signals of its own call."""
    B = 5
    net = _network(B, apca=False)
    plan = net._fused()
    assert plan is not None and plan.both is not None
    g = torch.Generator().manual_seed(11)
    net.act(torch.rand(B, 5, generator=g) * 2 - 1)
    kept = []
    schedule = [(set(), True), (set(), False), (set(), True), (set(), True), ({"f"}, True)]
    schedule += [({"f"}, False), (set(), False), (set(), True), ({"agent"}, True)]
    for paused, asked in schedule:
        obs = torch.rand(B, 5, generator=g) * 2 - 1
        reward, terminated = torch.randn(B, generator=g), torch.zeros(B, dtype=torch.bool)
        net.__dict__["_acts"] += 1  # (what the network's act_learn counts around the call)
        _, signals, table = plan.act_learn(
            obs, None, reward, terminated, None, None, paused, False, means=asked
        )
        assert (table is not None) == asked
        if asked:
            kept.append((signals, table))
    assert len({table.data_ptr() for _, table in kept}) == len(kept)
    for signals, table in kept:
        torch.testing.assert_close(table, signal_means(signals, B), rtol=1e-15, atol=0.0)


def _partly_fused_network(B: int) -> CoagentNetwork:
    """The network of _network without APCA, its critic on torch code (kernel="eager"):
    a plan that cannot run act and learn in one call."""
    nodes = {
        "lidar": Wire(BasisNode("identity", low=-1.0, high=1.0), ["obs"]),
        "f": Wire(QLambda(21, 2, init_std=1.0), ["lidar"]),
        "critic": Wire(TDCritic(normalize_step=True, kernel="eager"), ["f"]),
        "agent": Wire(QLambda(1, 4, normalize_step=True), ["f"]),
        "prims": Wire(BernoulliActor((4, 5), state_independent=True), critic="critic"),
        "out": Wire(Multiplexer(), ["agent", "prims"]),
    }
    space = spaces.Box(-1.0, 1.0, (5,))
    return CoagentNetwork(nodes, "out", observation_space=space, batch_size=B)


@needs_kernels
def test_a_partly_fused_plan_makes_the_table_by_torch():
    """A plan with an eager node runs act then learn (two calls): asked for the table it
    still hands one back, the definition applied to its signals, and without copies the
    signals' names in their place."""
    B = 4
    copied, named = _partly_fused_network(B), _partly_fused_network(B)
    assert copied._fused() is not None and copied._fused().both is None
    g = torch.Generator().manual_seed(8)
    obs = torch.rand(B, 5, generator=g) * 2 - 1
    assert torch.equal(copied.act(obs), named.act(obs))
    for _ in range(3):
        obs = torch.rand(B, 5, generator=g) * 2 - 1
        reward, terminated = torch.randn(B, generator=g), torch.zeros(B, dtype=torch.bool)
        inputs = (obs, None, reward, terminated, None, None, set(), False)
        outs = []
        for net, copies in ((copied, True), (named, False)):
            net.__dict__["_acts"] += 1  # (what the network's act_learn counts around the call)
            outs.append(net._fused().act_learn(*inputs, means=True, copies=copies))
        (action, signals, table), (action_n, names, table_n) = outs
        assert list(signals) == ["critic", "f", "agent"] and names == tuple(signals)
        assert torch.equal(action, action_n)
        assert torch.equal(table, signal_means(signals, B)) and torch.equal(table_n, table)


def _older(original, keywords):
    """``act_learn`` with an explicit signature that takes only ``keywords`` of
    (``signal_means``, ``copy_signals``): any other keyword is a TypeError."""
    if keywords == ():

        def act_learn(self, obs, reward, terminated, truncated, mask=None, final_obs=None):
            inputs = (obs, reward, terminated, truncated)
            return original(self, *inputs, mask=mask, final_obs=final_obs)

    else:
        assert keywords == ("signal_means",)

        def act_learn(
            self, obs, reward, terminated, truncated, mask=None, final_obs=None, signal_means=False
        ):
            return original(
                self, obs, reward, terminated, truncated, mask=mask, final_obs=final_obs,
                signal_means=signal_means,
            )  # fmt: skip

    return act_learn


@needs_kernels
@pytest.mark.parametrize("keywords", [(), ("signal_means",)])
def test_a_learner_lacking_either_keyword_is_called_without_them(tmp_path, monkeypatch, keywords):
    """The trainer asks for the table only of an act_learn that takes both keywords (read
    from its signature); one that takes neither, or signal_means alone, is called the
    plain way, and the trainer computes td_abs itself: the network's own table's values
    (to float64 rounding)."""
    rows = {
        "network": _paper_rows(tmp_path / "network", 30, monkeypatch),
        "older": _paper_rows(tmp_path / "older", 30, monkeypatch, lambda f: _older(f, keywords)),
    }
    assert len(rows["network"]) == len(rows["older"]) == 2
    for a, b in zip(rows["network"], rows["older"], strict=True):
        assert a["steps"] == b["steps"] and a["return"] == b["return"]
        for key in ("td_abs/agent", "td_abs/critic", "td_abs/features"):
            assert a[key] > 0 and b[key] == pytest.approx(a[key], rel=1e-14)


def test_takes_reads_the_keyword_from_the_signature():
    """``_takes``: a keyword in the signature, not one swallowed by ``**kwargs``; where no
    signature can be read (a builtin such as ``next``), no."""

    def plain(obs, mask=None, **kwargs):
        return obs

    def asks(obs, signal_means=False):
        return obs

    assert _takes(asks, "signal_means") and not _takes(asks, "copy_signals")
    assert not _takes(plain, "signal_means")
    with pytest.raises(ValueError):
        inspect.signature(next)  # (the premise: no signature to read)
    assert not _takes(next, "signal_means")


@needs_kernels
def test_the_divergence_guard_names_the_first_nodes_every_trial(tmp_path):
    """Two nodes non-finite at the first step, the critic (the table's first row) in both
    trials and the agent (its last) in trial 0: the guard names the critic and both
    trials."""

    def poisoned():
        env, net = paper_setup(2, "cpu")
        with torch.no_grad():
            net.nodes["critic"].weight[:] = float("nan")
            net.nodes["agent"].weight[0] = float("nan")
        return env, net

    env, net = poisoned()  # (the premise, on a twin: which rows of the table are not finite)
    action = net.act(env.reset(seed=0))
    obs, reward, terminated, _, _ = env.step(action)
    _, names, table = net.act_learn(
        obs, reward, terminated, None, signal_means=True, copy_signals=False
    )
    assert names == ("critic", "features", "agent")
    assert (~torch.isfinite(table)).tolist() == [[True, True], [False, False], [True, False]]
    env, net = poisoned()
    settings = TrainerSettings(episodes=2, progress=False, trial_step_cap=60)
    message = r"node 'critic' produced a non-finite TD error at step 1 \(trials \[0, 1\]\)"
    with pytest.raises(DivergenceError, match=message):
        Trainer(net, env, tmp_path, settings, tensorboard=False).run()
