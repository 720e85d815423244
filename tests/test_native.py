"""The native kernels against the eager torch code they replace, the plan, and the noise stream.

Each population is built twice from the same seed, once with
``kernel="eager"`` and once on its kernel (``native.fuse``), and both are fed the
same inputs, uniform draws, rewards, episode ends, credit gates and masks.
On about a third of the steps some replicas are truncated, after a pass at
random final inputs (``act_final``). They must choose the same actions and
keep the same weights and traces up to float rounding: the kernels sum dot
products in another order, so 1e-5 relative (a few hundred float ulps after
tens of steps) is the tolerance; a wrong rule (a missing decay, a trace on
the wrong action) is off by far more.
"""

from __future__ import annotations

import importlib
import os
import platform
import re
import subprocess
import sys

import pytest
import torch
from gymnasium import spaces

from coagents import native
from coagents.native.fused import FusedNode
from coagents.network import CoagentNetwork, Wire
from coagents.node import OutputSpec
from coagents.nodes import BasisNode, Concat, Multiplexer
from coagents.noise import UniformNoise
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from tests.helpers import ROOT, build_node

# the module (coagents.native.library is also the name of its function library())
native_library = importlib.import_module("coagents.native.library")

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler")

B, STEPS = 3, 40


def _pair(make, inputs, seed=5):
    """The same population built twice: on its torch code, and on its kernel."""
    eager = build_node(make(kernel="eager"), inputs, batch_size=B, seed=seed)
    fast = native.fuse(build_node(make(kernel="native"), inputs, batch_size=B, seed=seed))
    assert isinstance(fast, FusedNode) and not isinstance(eager, FusedNode)
    return eager, fast


def _drive(eager, fast, make_inputs, *, gates=None, masks=False, critic=False, seed=0):
    """Step both populations identically; compare every output and all state."""
    g = torch.Generator().manual_seed(seed)
    for step in range(STEPS):
        truncated = None
        if step and torch.rand((), generator=g) < 0.3:  # a truncation: the final pass first
            final, truncated = make_inputs(g), torch.rand(B, generator=g) < 0.5
            noise = torch.rand(fast.noise_shape(), generator=g) if fast.stochastic else None
            final_e = eager.act_final(*final, noise=noise)
            final_f = fast.act_final(*final, noise=noise)
            torch.testing.assert_close(final_f, final_e, rtol=1e-5, atol=1e-6)
        inputs = make_inputs(g)
        noise = torch.rand(fast.noise_shape(), generator=g) if fast.stochastic else None
        out_e = eager.act(*inputs, noise=noise)
        out_f = fast.act(*inputs, noise=noise)
        if out_e.dtype == torch.long:
            assert torch.equal(out_e, out_f), f"step {step}: actions differ"
        else:
            torch.testing.assert_close(out_f, out_e, rtol=1e-5, atol=1e-6)
        if step == 0:
            continue
        reward = torch.randn(B, generator=g)
        done = torch.rand(B, generator=g) < 0.15
        kwargs = {}
        if gates is not None:
            kwargs["active"] = gates(g)
        if masks:
            kwargs["mask"] = torch.rand(B, generator=g) < 0.7
        if critic:
            kwargs["td_error"] = torch.randn(B, generator=g)
        delta_e = eager.learn(reward, done, truncated, **kwargs)
        delta_f = fast.learn(reward, done, truncated, **kwargs)
        if delta_e is not None:
            torch.testing.assert_close(delta_f, delta_e, rtol=1e-5, atol=1e-5)
        if step % 7 == 0:  # learn has updated the weights when it returns
            torch.testing.assert_close(fast.weight, eager.weight, rtol=1e-5, atol=1e-6)
    state_e, state_f = eager.state_dict(), fast.state_dict()
    assert state_e.keys() == state_f.keys()
    for key in state_e:
        torch.testing.assert_close(state_f[key], state_e[key], rtol=1e-5, atol=1e-6, msg=key)


def _real(d):
    return lambda g: (torch.rand(B, d, generator=g) * 2 - 1,)


def _binary(d):
    return lambda g: (torch.randint(0, 2, (B, d), generator=g),)


@pytest.mark.parametrize("algorithm", ["watkins", "sarsa"])
@pytest.mark.parametrize("traces", ["accumulating", "replacing"])
@pytest.mark.parametrize("n_units", [7, 1])
def test_q_lambda_native_matches_eager(algorithm, traces, n_units):
    def make(kernel):
        return QLambda(
            n_units,
            3,
            alpha=0.2,
            lam=0.8,
            epsilon=0.3,  # frequent exploration: trace cutting is exercised
            algorithm=algorithm,
            traces=traces,
            normalize_step=True,
            tie_break="first",
            init_std=0.5,
            kernel=kernel,
        )

    eager, fast = _pair(make, 5)
    gates = lambda g: torch.rand(B, n_units, generator=g) < 0.6  # noqa: E731
    _drive(eager, fast, _real(5), gates=gates, masks=True)


@pytest.mark.parametrize("traces", ["accumulating", "replacing"])
def test_q_lambda_native_one_unit_over_many_inputs_matches_eager(traces):
    # one unit's update runs in blocks of 64 input rows (the agent: 1001 inputs):
    # 150 inputs and the bias span two whole blocks and a part
    def make(kernel):
        return QLambda(1, 4, alpha=0.2, lam=0.8, epsilon=0.3, traces=traces,
                       normalize_step=True, init_std=0.5, kernel=kernel)  # fmt: skip

    eager, fast = _pair(make, 150)
    _drive(eager, fast, _real(150), gates=lambda g: torch.rand(B, 1, generator=g) < 0.6,
           masks=True)  # fmt: skip


@pytest.mark.parametrize("n_units", [40, 16, 7])
def test_q_lambda_native_binary_units_explore_and_exploit_as_eager(n_units):
    # the paper's features: two actions, one draw, first-maximum ties (a vectorised path,
    # 16 units at a time); frequent exploration and tied zero weights in half the units
    def make(kernel):
        return QLambda(n_units, 2, alpha=0.2, lam=0.8, epsilon=0.4, tie_break="first",
                       init_std=0.5, normalize_step=True, kernel=kernel)  # fmt: skip

    eager, fast = _pair(make, 5)
    for q in (eager, fast):
        q._parameters["weight"].data[:, :, : n_units // 2 * 2] = 0.0  # ties
    _drive(eager, fast, _real(5), gates=lambda g: torch.rand(B, n_units, generator=g) < 0.6,
           masks=True)  # fmt: skip


def test_q_lambda_native_random_tie_breaking_on_binary_inputs():
    # zero initial weights: every action is tied at first, so the tie draws decide
    def make(kernel):
        return QLambda(
            1, 10, alpha=0.3, epsilon=0.05, init_value=2.0, normalize_step=True, kernel=kernel
        )

    eager, fast = _pair(make, [OutputSpec((40,), n_actions=2)])
    _drive(eager, fast, _binary(40))


@pytest.mark.parametrize("traces", ["accumulating", "replacing"])
def test_td_critic_native_matches_eager(traces):
    def make(kernel):
        return TDCritic(alpha=0.1, lam=0.7, traces=traces, normalize_step=True, kernel=kernel)

    eager, fast = _pair(make, [OutputSpec((30,), n_actions=2)])
    _drive(eager, fast, _binary(30), masks=True)


@pytest.mark.parametrize("state_independent", [True, False])
def test_bernoulli_actor_native_matches_eager(state_independent):
    def make(kernel):
        return BernoulliActor(
            (4, 5), alpha=0.5, lam=0.6, state_independent=state_independent, kernel=kernel
        )

    eager, fast = _pair(make, 6)
    group = lambda g: (torch.rand(B, 4, 1, generator=g) < 0.5).expand(B, 4, 5)  # noqa: E731
    _drive(eager, fast, _real(6), gates=group, masks=True, critic=True)


def _one_hot(d):
    # one entry on per replica, as a one-hot node's output: d - 1 exact zeros
    return lambda g: (torch.nn.functional.one_hot(torch.randint(0, d, (B,), generator=g), d),)


def _sparse(d):
    # binary features, each on with probability 0.2 (some rows all zero but the bias)
    return lambda g: ((torch.rand(B, d, generator=g) < 0.2).float(),)


SPARSE_INPUTS = {"one_hot": _one_hot, "sparse": _sparse}


@pytest.mark.parametrize("inputs", list(SPARSE_INPUTS))
@pytest.mark.parametrize("traces", ["accumulating", "replacing"])
@pytest.mark.parametrize("n_units", [7, 1])
def test_q_lambda_native_matches_eager_on_inputs_with_exact_zeros(inputs, traces, n_units):
    """The kernel's branches on x == 0 (replacing traces set only where x != 0; one unit's
    Q values summed over the nonzero rows only, 16 or 8 at a time) give the eager result:
    an entry that is off keeps, uses and decays its traces. 20 inputs and the bias span a
    whole vector block of the row search and its tail; gates, masks and truncations."""

    def make(kernel):
        return QLambda(n_units, 3, alpha=0.2, lam=0.8, epsilon=0.3, traces=traces,
                       normalize_step=True, tie_break="first", init_std=0.5,
                       kernel=kernel)  # fmt: skip

    eager, fast = _pair(make, 20)
    gates = lambda g: torch.rand(B, n_units, generator=g) < 0.6  # noqa: E731
    _drive(eager, fast, SPARSE_INPUTS[inputs](20), gates=gates, masks=True)


@pytest.mark.parametrize("inputs", list(SPARSE_INPUTS))
def test_bernoulli_actor_native_matches_eager_on_inputs_with_exact_zeros(inputs):
    """A Bernoulli actor over one-hot or sparse binary inputs, gated per group: the
    entries that are off take no score but keep, use and decay their traces."""

    def make(kernel):
        return BernoulliActor((4, 5), alpha=0.5, lam=0.6, init_std=0.5, kernel=kernel)

    eager, fast = _pair(make, 20)
    group = lambda g: (torch.rand(B, 4, 1, generator=g) < 0.5).expand(B, 4, 5)  # noqa: E731
    _drive(eager, fast, SPARSE_INPUTS[inputs](20), gates=group, masks=True, critic=True)


def test_learn_has_updated_the_weights_and_traces_when_it_returns():
    # no update is left pending for a later call: every read after learn is exact
    unit = native.fuse(build_node(QLambda(4, 2, alpha=0.5, init_std=1.0), 3, batch_size=2))
    twin = build_node(QLambda(4, 2, alpha=0.5, init_std=1.0, kernel="eager"), 3, batch_size=2)
    x, noise = torch.rand(2, 3), torch.rand(unit.noise_shape())
    for q in (unit, twin):
        q.act(x, noise=noise)
        q.act(x, noise=noise)
    before = unit._parameters["weight"].clone()
    for q in (unit, twin):
        q.learn(torch.ones(2), torch.zeros(2, dtype=torch.bool))
    assert not torch.equal(unit._parameters["weight"], before)
    torch.testing.assert_close(unit._parameters["weight"], twin.weight, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(unit._buffers["trace"], twin.trace, rtol=1e-6, atol=1e-7)


def test_network_on_native_kernels_matches_eager():
    def network(kernel):
        nodes = {
            "features": dict(
                module=QLambda(30, 2, alpha=0.01, init_std=1.0, tie_break="first", kernel=kernel),
                inputs=["obs"],
            ),
            "critic": dict(
                module=TDCritic(normalize_step=True, kernel=kernel), inputs=["features"]
            ),
            "agent": dict(
                module=QLambda(1, 3, alpha=0.2, normalize_step=True, kernel=kernel),
                inputs=["features"],
            ),
            "primitives": dict(
                module=BernoulliActor((3, 4), state_independent=True, kernel=kernel),
                critic="critic",
            ),
            "action": dict(module=Multiplexer(), inputs=["agent", "primitives"]),
        }
        return CoagentNetwork(
            nodes,
            output="action",
            observation_space=spaces.Box(-1.0, 1.0, (6,)),
            batch_size=B,
            seed=3,
        )

    eager, fast = network("eager"), network("native")
    assert set(eager.kernels().values()) == {"eager"}
    assert set(fast.kernels().values()) == {"native"}
    g = torch.Generator().manual_seed(0)
    for step in range(60):
        obs = torch.rand(B, 6, generator=g) * 2 - 1
        noise, final_noise = (
            {
                name: torch.rand(fast.nodes[name].noise_shape(), generator=g)
                for name in ("features", "agent", "primitives")
            }
            for _ in range(2)
        )
        final, truncated = None, None
        if step and step % 4 == 0:  # some replicas truncated: a pass at final observations
            final = torch.rand(B, 6, generator=g) * 2 - 1
            truncated = torch.rand(B, generator=g) < 0.6
        kwargs = dict(final_obs=final, noise=noise, final_noise=final_noise)
        assert torch.equal(eager.act(obs, **kwargs), fast.act(obs, **kwargs)), step
        if step:
            reward, done = torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.1
            signals_e = eager.learn(reward, done, truncated)
            signals_f = fast.learn(reward, done, truncated)
            for key in signals_e:
                torch.testing.assert_close(signals_f[key], signals_e[key], rtol=1e-5, atol=1e-5)
    for key, value in eager.state_dict().items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(fast.state_dict()[key], value, rtol=1e-5, atol=1e-6)


def _space(d=3):
    return spaces.Box(-1.0, 1.0, (d,))


def test_kernel_setting_errors_name_the_node():
    with pytest.raises(ValueError, match="kernel must be one of"):
        QLambda(2, 2, kernel="fast")
    with pytest.raises(ValueError, match="node 'feat': kernel='native' but its dtype"):
        CoagentNetwork({"feat": Wire(QLambda(2, 2, kernel="native"), ["obs"])}, "feat").setup(
            _space(), dtype=torch.float64
        )
    with pytest.raises(ValueError, match="'policy': kernel='native' but SoftmaxActor has no"):
        nodes = {
            "critic": Wire(TDCritic(), ["obs"]),
            "policy": Wire(SoftmaxActor(2, 3, kernel="native"), ["obs"], critic="critic"),
        }
        CoagentNetwork(nodes, "policy").setup(_space())
    with pytest.raises(ValueError, match="softmax exploration has no kernel"):
        net = CoagentNetwork({"q": Wire(QLambda(2, 2, exploration="softmax", kernel="native"),
                                        ["obs"])}, "q")  # fmt: skip
        net.setup(_space())
    auto = CoagentNetwork({"q": Wire(QLambda(2, 2, exploration="softmax"), ["obs"])}, "q")
    assert auto.setup(_space()).kernels() == {"q": "eager"}  # softmax exploration: eager, silently


def test_a_node_set_to_eager_runs_its_torch_code_between_fused_ones():
    def network(agent_kernel):
        nodes = {
            "f": Wire(QLambda(20, 2, init_std=1.0, tie_break="first"), ["obs"]),
            "critic": Wire(TDCritic(normalize_step=True), ["f"]),
            "agent": Wire(QLambda(1, 4, normalize_step=True, kernel=agent_kernel), ["f"]),
            "prims": Wire(BernoulliActor((4, 5), state_independent=True), critic="critic"),
            "out": Wire(Multiplexer(), ["agent", "prims"]),
        }
        return CoagentNetwork(nodes, "out", observation_space=_space(5), batch_size=B, seed=1)

    mixed, fused = network("eager"), network("auto")
    assert mixed.kernels()["agent"] == "eager" and mixed.kernels()["prims"] == "native"
    _same_steps(mixed, fused, 5, steps=50, rtol=1e-5)


def _same_steps(a, b, d, steps=40, rtol=0.0, given_noise=False):
    """Drive two networks identically (with truncations, masks and, if ``given_noise``,
    draws given by name); their actions agree and their state to ``rtol``."""
    g = torch.Generator().manual_seed(2)
    for step in range(steps):
        obs = torch.rand(B, d, generator=g) * 2 - 1
        final = truncated = None
        if step and step % 5 == 0:
            final = torch.rand(B, d, generator=g) * 2 - 1
            truncated = torch.rand(B, generator=g) < 0.5
        noise = None
        if given_noise:
            noise = {n: torch.rand(a.nodes[n].noise_shape(), generator=g) for n in a._sampled}
        kwargs = dict(final_obs=final, noise=noise)
        assert torch.equal(a.act(obs, **kwargs), b.act(obs, **kwargs)), step
        if step:
            reward, done = torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.1
            mask = torch.rand(B, generator=g) < 0.8
            sa = a.learn(reward, done, truncated, mask=mask)
            sb = b.learn(reward, done, truncated, mask=mask)
            assert list(sa) == list(sb)
            for key in sa:
                torch.testing.assert_close(sb[key], sa[key], rtol=rtol, atol=rtol)
    for key, value in a.state_dict().items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(b.state_dict()[key], value, rtol=rtol, atol=rtol, msg=key)


def test_a_node_without_kernel_between_fused_ones_matches_the_eager_network():
    # the actor-critic agent (a softmax actor: no kernel) between fused features and primitives
    from coagents.units import SoftmaxActor as Softmax

    def network(kernel):
        nodes = {
            "lidar": Wire(BasisNode("identity", low=-1.0, high=1.0), ["obs"]),
            "f": Wire(QLambda(20, 2, init_std=1.0, tie_break="first", kernel=kernel), ["lidar"]),
            "critic": Wire(TDCritic(normalize_step=True, kernel=kernel), ["f"]),
            "agent": Wire(Softmax(1, 4, kernel="eager"), ["f"], critic="critic"),
            "prims": Wire(BernoulliActor((4, 5), state_independent=True, kernel=kernel),
                          critic="critic"),
            "out": Wire(Multiplexer(), ["agent", "prims"]),
        }  # fmt: skip
        apca = {"k": 3, "groups": [["agent"], ["f", "prims"]]}
        return CoagentNetwork(nodes, "out", apca=apca, observation_space=_space(5), batch_size=B,
                              seed=4)  # fmt: skip

    eager, mixed = network("eager"), network("auto")
    assert mixed.kernels() == {
        "lidar": "native", "f": "native", "critic": "native", "agent": "eager",
        "prims": "native", "out": "native",
    }  # fmt: skip
    _same_steps(eager, mixed, 5, steps=60, rtol=1e-5)


def test_act_learn_is_act_then_learn_bit_for_bit():
    # with truncations (the final pass), masks, given draws, APCA pauses and trace resets
    def network():
        nodes = {
            "lidar": Wire(BasisNode("identity", low=-1.0, high=1.0), ["obs"]),
            "f": Wire(QLambda(20, 2, init_std=1.0, tie_break="first"), ["lidar"]),
            "critic": Wire(TDCritic(normalize_step=True), ["f"]),
            "agent": Wire(QLambda(1, 4, normalize_step=True, algorithm="sarsa"), ["f"]),
            "prims": Wire(BernoulliActor((4, 5), state_independent=True), critic="critic"),
            "out": Wire(Multiplexer(), ["agent", "prims"]),
        }
        apca = {"k": 3, "groups": [["agent"], ["f", "prims"]]}
        return CoagentNetwork(nodes, "out", apca=apca, observation_space=_space(5), batch_size=B)

    two, one = network(), network()
    assert two._fused().both is not None
    g = torch.Generator().manual_seed(7)
    obs = torch.rand(B, 5, generator=g)
    assert torch.equal(two.act(obs), one.act(obs))
    for step in range(50):
        obs = torch.rand(B, 5, generator=g) * 2 - 1
        reward, done = torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.1
        mask = torch.rand(B, generator=g) < 0.8
        final = truncated = None
        if step % 6 == 5:
            final = torch.rand(B, 5, generator=g) * 2 - 1
            truncated = torch.rand(B, generator=g) < 0.5
        noise = None
        if step % 9 == 4:
            noise = {"f": torch.rand(two.nodes["f"].noise_shape(), generator=g)}
        action = two.act(obs, final_obs=final, noise=noise)
        signals = two.learn(reward, done, truncated, mask=mask)
        action_1, signals_1 = one.act_learn(
            obs, reward, done, truncated, mask=mask, final_obs=final, noise=noise
        )
        assert torch.equal(action, action_1), step
        assert list(signals) == list(signals_1)
        assert all(torch.equal(signals[k], signals_1[k]) for k in signals), step
    for key, value in two.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(one.state_dict()[key], value), key
    # the two calls' errors stay theirs: learn before two acts
    fresh = network()
    with pytest.raises(RuntimeError, match="learn\\(\\) needs a transition"):
        fresh.act_learn(obs, reward, done, None)


def _paper(trials):
    from coagents.bench import paper_setup

    return paper_setup(trials, "cpu")


def test_the_number_of_threads_never_changes_a_result():
    results = []
    for threads in (1, 2, 3):
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            env, net = _paper(9)  # enough work per step for the pool to split the trials
            action = net.act(env.reset(seed=0))
            for _ in range(30):
                obs, reward, terminated, truncated, _ = env.step(action)
                action = net.act(obs)
                signals = net.learn(reward, terminated, truncated)
            results.append((action, signals, net.state_dict()))
        finally:
            torch.set_num_threads(previous)
    for action, signals, state in results[1:]:
        assert torch.equal(action, results[0][0])
        assert all(torch.equal(signals[k], results[0][1][k]) for k in signals)
        for key, value in state.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(value, results[0][2][key]), key
    assert native.kernels().pool_workers() >= 1  # the 2- and 3-thread runs used the pool


def _march_accepted(march: str) -> bool:
    compiler = native_library._compiler()
    probe = [compiler, f"-march={march}", "-x", "c", "-E", "-"]
    return subprocess.run(probe, input="", capture_output=True).returncode == 0


def test_every_instruction_set_build_computes_the_same_bits():
    # the kernels' AVX-512 and AVX2 paths must compute exactly what their plain
    # loops compute: whole runs (tests/native_digest.py) built for the machine,
    # for AVX2 where the CPU has it, and for the plain x86-64 baseline
    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the instruction-set builds are named for x86-64")
    flags = native_library._cpu_fingerprint().split()  # (the CPU's feature flags)
    marches = ["native", "x86-64"] + (["x86-64-v3"] if "avx2" in flags else [])
    marches = [m for m in marches if _march_accepted(m)]
    runs = {
        march: subprocess.Popen(
            [sys.executable, "-m", "tests.native_digest"],
            cwd=ROOT,
            env=dict(os.environ, COAGENTS_NATIVE_MARCH=march),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for march in marches
    }
    digests = {}
    for march, run in runs.items():
        out, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
        kernels, digests[march] = out.split()
        assert kernels == "native", f"{march}: the kernels were not built\n{err}"
    assert len(set(digests.values())) == 1, digests


def test_a_tensor_replaced_or_moved_is_never_handed_to_the_kernels():
    env, net = _paper(2)
    action = net.act(env.reset(seed=0))
    features = net.nodes["features"]
    plan = net._fused()
    # a buffer replaced by one of another dtype: a clear error, not a wrong read
    trace = features._buffers["trace"]
    features._buffers["trace"] = trace.double()
    assert not plan.valid()
    with pytest.raises(RuntimeError, match="node 'features': 'trace' must be a contiguous CPU "
                                           "torch.float32 tensor"):  # fmt: skip
        net.act(env.step(action)[0])
    # replaced by a fitting tensor: the plan is bound again and reads the new one
    features._buffers["trace"] = trace.clone()
    action = net.act(env.step(action)[0])
    assert net._fused() is not plan and net._fused().valid()
    # a parameter's storage swapped under it (param.data = ...): caught too
    plan = net._fused()
    weight = features._parameters["weight"]
    weight.data = weight.data.clone()
    assert not plan.valid()
    net.act(env.step(action)[0])
    assert net._fused() is not plan and net._fused().valid()


def test_every_tensor_handed_to_the_kernels_is_watched():
    """Each node tensor C reads or writes, given new storage (``t.data = x``),
    replaced in its module or removed from it: the plan is no longer valid,
    and the next step binds the node's tensors as they are then."""
    env, net = _paper(2)
    action = net.act(env.reset(seed=0))
    plan = net._fused()
    dicts = [d for m in net.nodes.values() for d in (m._parameters, m._buffers)]
    held = {id(t) for t in plan._held}
    bound = [(d, k) for d in dicts for k, t in d.items() if id(t) in held]
    assert len(bound) >= 30 and any(d is net.nodes["features"]._buffers for d, _ in bound)
    for container, key in bound:
        tensor = container[key]
        tensor.data = tensor.data.clone()  # new storage under the same tensor
        assert not plan.valid(), key
        action = net.act(env.step(action)[0])
        plan = net._fused()
        assert plan.valid(), key
        replacement = tensor.detach().clone()
        if isinstance(tensor, torch.nn.Parameter):
            replacement = torch.nn.Parameter(replacement, requires_grad=tensor.requires_grad)
        container[key] = replacement  # replaced in its module
        assert not plan.valid(), key
        action = net.act(env.step(action)[0])
        plan = net._fused()
        del container[key]  # removed
        assert not plan.valid(), key
        container[key] = replacement
        action = net.act(env.step(action)[0])
        assert net._fused().valid(), key


def test_what_act_learn_returns_is_never_overwritten_by_later_steps():
    """The action and TD errors of each fused step are the caller's to keep:
    later steps (the fused one and, on truncations, the two calls) leave them
    as they were returned."""
    env, net = _paper(3)
    assert net.kernels()["features"] == "native"
    obs = env.reset(seed=1)
    action = net.act(obs)
    kept = []
    for step in range(30):
        obs, reward, terminated, _, _ = env.step(action)
        cut = torch.tensor([True, False, True]) if step % 10 == 9 else None  # (a time limit)
        final = None if cut is None else obs
        action, signals = net.act_learn(obs, reward, terminated, cut, final_obs=final)
        returned = [action, *signals.values()]
        kept.append((returned, [t.clone() for t in returned]))
    for step, (returned, copies) in enumerate(kept):
        for tensor, copy in zip(returned, copies, strict=True):
            assert torch.equal(tensor, copy), step


def test_a_buffer_given_new_storage_is_the_one_the_kernels_update():
    env, net = _paper(2)
    action = net.act(env.reset(seed=0))
    features = net.nodes["features"]
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(action)
        action, _ = net.act_learn(obs, reward, terminated, truncated)
    old = features.trace.clone()
    assert old.abs().sum() > 0
    features.trace.data = torch.zeros_like(old)  # the old storage is freed here
    obs, reward, terminated, truncated, _ = env.step(action)
    net.act_learn(obs, reward, terminated, truncated)
    assert features.trace.abs().sum() > 0  # C wrote the new storage, not the freed one


def test_moving_to_float64_falls_back_to_eager():
    env, net = _paper(2)
    action = net.act(env.reset(seed=0))
    obs, reward, terminated, truncated, _ = env.step(action)
    net.act(obs)
    net.learn(reward, terminated, truncated)
    expected = net.nodes["features"].weight.double()
    net.double()
    assert set(net.kernels().values()) == {"eager"}
    torch.testing.assert_close(net.nodes["features"].weight, expected)
    net.act(obs.double())
    net.float()
    assert set(net.kernels().values()) == {"native"}


# -- the noise stream ----------------------------------------------------------------


def _splitmix_reference(key: int, position: int, count: int) -> torch.Tensor:
    """The stream's definition (network.c's uniform_fill) in Python integers."""
    mask, out = 2**64 - 1, []
    for i in range(count):
        z = (key + (position + i + 1) * 0x9E3779B97F4A7C15) & mask
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        z ^= z >> 31
        out.append((z >> 40) / 2**24)  # 24 random bits, exact in float32
    return torch.tensor(out, dtype=torch.float32)


def test_native_noise_is_splitmix64_draw_for_draw():
    # every stretch (vector blocks and tails, positions across 2^64) as the definition
    fill = native.kernels().uniform_fill
    for count in (1, 7, 8, 9, 31, 200):
        for key, position in ((0, 0), (123456789, 5), (2**64 - 1, 2**64 - 3)):
            out = torch.empty(count)
            fill(key, position, count, out.data_ptr())
            assert torch.equal(out, _splitmix_reference(key, position, count)), (count, key)


def test_native_noise_is_uniform_and_resumes_exactly():
    noise = UniformNoise(7, torch.device("cpu"), torch.float32)
    assert noise.source == "splitmix64"
    u = noise.draw([(1_000_000,)])[0].clone()
    assert u.min() >= 0.0 and u.max() < 1.0
    # mean and variance of U(0, 1) over 1e6 draws: standard errors 2.9e-4 and 2.7e-4
    assert abs(u.mean().item() - 0.5) < 2e-3
    assert abs(u.var().item() - 1 / 12) < 2e-3
    counts = torch.histc(u, bins=10, min=0.0, max=1.0)
    assert (counts - 100_000).abs().max() < 2_000  # 6.7 standard errors
    state = noise.state_dict()
    after = [d.clone() for d in noise.draw([(5,), (2, 3)])]
    other = UniformNoise(99, torch.device("cpu"), torch.float32)
    other.load_state_dict(state)
    again = other.draw([(11,)])[0]  # one draw of the same stretch, split differently
    assert torch.equal(torch.cat([after[0], after[1].flatten()]), again)


def test_noise_seeds_give_different_streams():
    a = UniformNoise(0, torch.device("cpu"), torch.float32).draw([(1000,)])[0].clone()
    b = UniformNoise(1, torch.device("cpu"), torch.float32).draw([(1000,)])[0].clone()
    assert (a == b).float().mean() < 0.01


def test_native_disabled_uses_torch_noise_and_eager_code(tmp_path):
    code = (
        "import torch; from coagents.noise import UniformNoise; from coagents.bench import "
        "paper_setup;"
        "n = UniformNoise(0, torch.device('cpu'), torch.float32);"
        "env, net = paper_setup(1, 'cpu');"
        "print(n.source, set(net.kernels().values()) == {'eager'})"
    )
    env = dict(os.environ, COAGENTS_NATIVE="0")
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.split() == ["torch", "True"]


def test_missing_compiler_warns_and_falls_back(tmp_path):
    code = (
        "import warnings, torch; warnings.simplefilter('always');"
        "from coagents.bench import paper_setup;"
        "env, net = paper_setup(1, 'cpu'); print(set(net.kernels().values()) == {'eager'})"
    )
    env = dict(os.environ, CC="no-such-compiler", COAGENTS_NATIVE_CACHE=str(tmp_path), PATH="")
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip() == "True"
    assert "native kernels unavailable" in out.stderr


@pytest.mark.parametrize(
    "march, says",
    [("x86-64;rm", "COAGENTS_NATIVE_MARCH='x86-64;rm': expected a -march target"),
     ("no-such-cpu", "no-such-cpu")],
)  # fmt: skip
def test_a_bad_march_setting_warns_and_falls_back(tmp_path, march, says):
    code = (
        "import warnings; warnings.simplefilter('always');"
        "from coagents.bench import paper_setup;"
        "env, net = paper_setup(1, 'cpu'); print(set(net.kernels().values()) == {'eager'})"
    )
    env = dict(os.environ, COAGENTS_NATIVE_MARCH=march, COAGENTS_NATIVE_CACHE=str(tmp_path))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip() == "True"
    assert "native kernels unavailable" in out.stderr and says in out.stderr


def test_native_sigmoid_is_accurate_to_float_precision():
    # state-independent units: p = sigmoid(w), over logits across the whole float range
    w = torch.linspace(-100.0, 100.0, 200_001)
    unit = native.fuse(build_node(BernoulliActor(w.numel(), state_independent=True), 0))
    unit._parameters["weight"].copy_(w.view(1, -1, 1))
    action = unit.act(noise=torch.full((1, w.numel()), 0.5))[0]
    p = unit.p_cur[0]
    exact = torch.sigmoid(w.double())
    assert (p.double() - exact).abs().max() < 2e-7  # float32's spacing below 1 is 6e-8
    normal = exact > 1e-30
    assert ((p.double() - exact).abs() / exact)[normal].max() < 5e-7
    assert torch.equal(action, (p > 0.5).long())


def test_networks_on_native_kernels_copy_and_pickle():
    import copy
    import io

    from coagents.bench import paper_setup, run_steps

    env, net = paper_setup(2, "cpu")
    run_steps(env, net, net.act(env.reset(seed=0)), 5)  # (ends with a learn: copied after it)
    buffer = io.BytesIO()
    torch.save(net, buffer)
    buffer.seek(0)
    copies = [copy.deepcopy(net), torch.load(buffer, weights_only=False)]
    assert all(c.kernels() == net.kernels() for c in copies)
    assert set(net.kernels().values()) == {"native"}
    g = torch.Generator().manual_seed(0)
    for _ in range(10):  # all three continue identically
        obs = torch.rand(2, 20, generator=g) * 14
        reward, done = torch.randn(2, generator=g), torch.rand(2, generator=g) < 0.2
        actions = [n.act(obs) for n in (net, *copies)]
        assert all(torch.equal(actions[0], a) for a in actions[1:])
        for n in (net, *copies):
            n.learn(reward, done, None)


# -- the plan's arguments and mechanics (found by mutation testing of the fast paths) --


def _fused_network(seed=0):
    """Every node fused (act_learn is one call into C), on 5-D observations."""
    nodes = {
        "f": Wire(QLambda(20, 2, init_std=1.0, tie_break="first"), ["obs"]),
        "critic": Wire(TDCritic(normalize_step=True), ["f"]),
        "agent": Wire(QLambda(1, 4, normalize_step=True), ["f"]),
        "prims": Wire(BernoulliActor((4, 5), state_independent=True), critic="critic"),
        "out": Wire(Multiplexer(), ["agent", "prims"]),
    }
    net = CoagentNetwork(nodes, "out", observation_space=_space(5), batch_size=B, seed=seed)
    assert set(net.kernels().values()) == {"native"} and net._fused().both is not None
    return net


def _strided(t):
    """``t`` ``[B, ...]`` as a non-contiguous view of the same values."""
    return torch.stack([t, torch.zeros_like(t)], 1)[:, 0]


ODD_FORMS = {  # a step's argument in a form other than the trainer's, and how to make it
    "obs-float64": ("obs", lambda v: v.double()),
    "obs-strided": ("obs", lambda v: torch.cat([v, -v], 1)[:, :5]),
    "reward-float64": ("reward", lambda v: v.double()),
    "reward-strided": ("reward", _strided),
    "reward-[B,1]": ("reward", lambda v: v[:, None]),
    "terminated-strided": ("terminated", _strided),
    "terminated-int64": ("terminated", lambda v: v.long()),
    "truncated-strided": ("truncated", _strided),
    "truncated-float32": ("truncated", lambda v: v.float()),
    "mask-strided": ("mask", _strided),
    "mask-int64": ("mask", lambda v: v.long()),
}


@pytest.mark.parametrize("form", list(ODD_FORMS))
def test_step_arguments_of_any_dtype_or_layout_are_read_as_their_values(form):
    """What the kernels read is the argument's values, whatever its dtype and strides
    (converted first where C cannot read it as it is): the step is bit-identical to the
    one given contiguous float32 and bool tensors, through act_learn and act + learn."""
    key, odd = ODD_FORMS[form]
    plain, other = _fused_network(), _fused_network()
    g = torch.Generator().manual_seed(4)
    obs = torch.rand(B, 5, generator=g)
    assert torch.equal(plain.act(obs), other.act(odd(obs) if key == "obs" else obs))
    for step in range(30):
        args = dict(
            obs=torch.rand(B, 5, generator=g) * 2 - 1,
            reward=torch.randn(B, generator=g),
            terminated=torch.rand(B, generator=g) < 0.15,
            truncated=torch.rand(B, generator=g) < 0.5 if step % 4 == 3 else None,
            mask=torch.rand(B, generator=g) < 0.7,
        )
        final = torch.rand(B, 5, generator=g) if args["truncated"] is not None else None
        given = dict(args)
        if given[key] is not None:
            given[key] = odd(given[key])
        results = []
        for net, a in ((plain, args), (other, given)):
            if step % 3 == 2:  # the two calls (the plan's act and learn)
                action = net.act(a["obs"], final_obs=final)
                signals = net.learn(a["reward"], a["terminated"], a["truncated"], mask=a["mask"])
            else:
                action, signals = net.act_learn(
                    a["obs"], a["reward"], a["terminated"], a["truncated"], mask=a["mask"],
                    final_obs=final,
                )  # fmt: skip
            results.append((action, signals))
        (action, signals), (action_1, signals_1) = results
        assert torch.equal(action, action_1), step
        assert list(signals) == list(signals_1), step
        assert all(torch.equal(signals[k], signals_1[k]) for k in signals), (step, form)
    for key_, value in plain.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(other.state_dict()[key_], value), key_


@pytest.mark.parametrize(
    "name, value",
    [("reward", torch.zeros(B + 1)), ("reward", torch.zeros(1)),
     ("terminated", torch.zeros(B + 1, dtype=torch.bool)),
     ("terminated", torch.zeros(2, 2, dtype=torch.bool)), ("mask", torch.ones(B - 1).bool())],
)  # fmt: skip
def test_learn_arguments_of_another_size_are_refused(name, value):
    # the kernels read B values of each: one of another size never reaches them
    net = _fused_network()
    obs = torch.zeros(B, 5)
    net.act(obs)
    args = dict(reward=torch.zeros(B), terminated=torch.zeros(B, dtype=torch.bool), mask=None)
    args[name] = value
    message = re.escape(f"learn(): {name} must have shape ({B},), got {tuple(value.shape)}")
    with pytest.raises(ValueError, match=message):
        net.act_learn(obs, args["reward"], args["terminated"], None, mask=args["mask"])
    net.act(obs)
    with pytest.raises(ValueError, match=message):
        net.learn(args["reward"], args["terminated"], None, mask=args["mask"])


@pytest.mark.parametrize("shape", [(5, B), (1, 5 * B), (B, 4), (B, 6), (B, 2, 5)])
def test_observations_of_another_shape_are_refused(shape):
    # [B, 5] floats are what the plan reads: neither fewer (read past the tensor's end),
    # nor more, nor the same number in other rows
    net = _fused_network()
    net.act(torch.zeros(B, 5))
    with pytest.raises(ValueError, match=r"obs must be \[3, 5\]"):
        net.act(torch.zeros(shape))
    with pytest.raises(ValueError, match=r"obs must be \[3, 5\]"):
        net.act_learn(torch.zeros(shape), torch.zeros(B), torch.zeros(B, dtype=torch.bool), None)


@pytest.mark.parametrize(
    "flags, rows",
    [(torch.tensor([0, 0, 1]), [2]),  # int64: the set flag is not in the first B bytes
     (torch.tensor([0.0, 0.0, 1.0]), [2]),
     (torch.tensor([False, False, False, False, True, False])[::2], [2]),  # [F, F, T], strided
     (torch.tensor([False, False, False, True]), [3])],  # one more flag than replicas
)  # fmt: skip
def test_act_learn_finds_a_truncation_however_the_flags_are_given(flags, rows):
    # act_learn's check of a truncation without final_obs reads the flags as torch does
    net = _fused_network()
    obs = torch.zeros(B, 5)
    net.act(obs)
    with pytest.raises(RuntimeError, match=rf"replicas \[{rows[0]}\] were truncated.*final_obs"):
        net.act_learn(obs, torch.zeros(B), torch.zeros(B, dtype=torch.bool), flags)


def test_act_learn_draws_from_the_stream_again_after_a_step_given_its_draws():
    # without APCA (no pause resets the ops): a step given draws, then steps drawing
    # their own, through act_learn and through act + learn, stay bit-identical
    two, one = _fused_network(), _fused_network()
    g = torch.Generator().manual_seed(3)
    obs = torch.rand(B, 5, generator=g)
    assert torch.equal(two.act(obs), one.act(obs))
    for step in range(12):
        obs, reward = torch.rand(B, 5, generator=g), torch.randn(B, generator=g)
        done = torch.rand(B, generator=g) < 0.2
        noise = None
        if step % 4 == 1:
            noise = {"f": torch.rand(two.nodes["f"].noise_shape(), generator=g)}
        action = two.act(obs, noise=noise)
        signals = two.learn(reward, done, None)
        action_1, signals_1 = one.act_learn(obs, reward, done, None, noise=noise)
        assert torch.equal(action, action_1), step
        assert all(torch.equal(signals[k], signals_1[k]) for k in signals), step


def test_a_network_given_a_new_noise_stream_draws_from_it():
    # the plan reads its draws from the stream it was bound with: a stream replaced
    # (net.noise = ...) makes it bind again, so the next act draws from the new one
    net, twin = _fused_network(), _fused_network()
    obs = torch.rand(B, 5, generator=torch.Generator().manual_seed(0))
    assert torch.equal(net.act(obs), twin.act(obs))
    plan = net._fused()
    net.noise = UniformNoise(99, torch.device("cpu"), torch.float32)
    assert not plan.valid()
    stream = UniformNoise(99, torch.device("cpu"), torch.float32)
    draws = stream.draw([twin.nodes[n].noise_shape() for n in twin._sampled])
    noise = {name: d.clone() for name, d in zip(twin._sampled, draws, strict=True)}
    for _ in range(3):
        assert torch.equal(net.act(obs), twin.act(obs, noise=noise))
        draws = stream.draw([twin.nodes[n].noise_shape() for n in twin._sampled])
        noise = {name: d.clone() for name, d in zip(twin._sampled, draws, strict=True)}


def test_any_tensor_removed_from_a_node_invalidates_the_plan():
    """Each parameter and buffer of every node (those C does not use too, and the last
    one the plan watches), removed from its module: the plan is no longer valid; put
    back as it was bound, it is valid again."""
    from coagents.bench import paper_setup

    env, net = paper_setup(2, "cpu")
    net.act(env.reset(seed=0))
    plan = net._fused()
    removed = 0
    for module in net.nodes.values():
        for container in (module._buffers, module._parameters):
            items = list(container.items())
            for key, _ in items:
                del container[key]
                assert not plan.valid(), key
                container.clear()
                container.update(items)  # (the same tensors, in the same order)
                assert plan.valid(), key
                removed += 1
    assert removed >= 30


def _mixed_pair(make_nodes, steps=40, given_noise=False):
    """The network of ``make_nodes(kernel)`` all eager and on its kernels (where it has
    them), driven identically (with truncations, masks and, if ``given_noise``, draws
    given by name): the same actions, and TD errors and state to float rounding."""

    def network(kernel):
        return CoagentNetwork(make_nodes(kernel), "out", observation_space=_space(5),
                              batch_size=B, seed=1)  # fmt: skip

    eager, mixed = network("eager"), network("auto")
    assert set(eager.kernels().values()) == {"eager"}
    _same_steps(eager, mixed, 5, steps=steps, rtol=1e-5, given_noise=given_noise)
    return mixed


def _agent_network(agent_kernel="auto", critic_kernel="auto", mux=Multiplexer):
    def make_nodes(kernel):
        k = lambda own: "eager" if kernel == "eager" else own  # noqa: E731
        return {
            "f": Wire(QLambda(20, 2, init_std=1.0, tie_break="first", kernel=k("auto")),
                      ["obs"]),
            "critic": Wire(TDCritic(normalize_step=True, kernel=k(critic_kernel)), ["f"]),
            "agent": Wire(QLambda(1, 4, normalize_step=True, kernel=k(agent_kernel)), ["f"]),
            "prims": Wire(BernoulliActor((4, 5), state_independent=True, kernel=k("auto")),
                          critic="critic"),
            "out": Wire(Multiplexer() if kernel == "eager" else mux(), ["agent", "prims"]),
        }  # fmt: skip

    return make_nodes


def test_given_draws_reach_every_segment_of_a_mixed_network():
    # an eager node splits the act into two native segments; given draws switch off
    # only the draw op (the first segment's first op), never the second segment's first
    mixed = _mixed_pair(_agent_network(agent_kernel="eager"), given_noise=True)
    assert mixed.kernels()["agent"] == "eager" and mixed.kernels()["prims"] == "native"


def test_fused_actors_read_the_td_errors_of_an_eager_critic():
    mixed = _mixed_pair(_agent_network(critic_kernel="eager"))
    assert mixed.kernels()["critic"] == "eager" and mixed.kernels()["prims"] == "native"


class _OwnMultiplexer(Multiplexer):
    """A subclass: no kernel (bindings match exact classes), so it runs its torch code."""


class _CopyingMultiplexer(Multiplexer):
    """As :class:`_OwnMultiplexer`, keeping a copy of the selector (see the next test)."""

    def act(self, selector, *sources, noise=None):
        return super().act(selector.clone(), *sources, noise=noise)


def test_fused_learners_behind_an_eager_multiplexer_get_its_credit_gates():
    mixed = _mixed_pair(_agent_network(mux=_CopyingMultiplexer))
    assert mixed.kernels()["out"] == "eager" and mixed.kernels()["agent"] == "native"
    assert mixed._fused().python_gates  # (the gates are copied from the torch code)


def test_an_eager_multiplexer_behind_a_fused_selector_matches_the_eager_network():
    # the multiplexer keeps its selector as its selection: what torch code is given of a
    # fused node's output must be a copy, or C overwrites it at the next act (found by
    # mutation testing: selection_prev then equalled selection_cur, the gates were wrong)
    mixed = _mixed_pair(_agent_network(mux=_OwnMultiplexer))
    assert mixed.kernels()["out"] == "eager" and mixed.kernels()["agent"] == "native"


def test_act_learn_before_any_act_fails_as_act_then_learn_would():
    # act() then learn() on a fresh network: the act is made, then learn raises; the
    # network then goes on exactly as one that made that act
    net, twin = _fused_network(), _fused_network()
    g = torch.Generator().manual_seed(5)
    obs, obs_1 = torch.rand(B, 5, generator=g), torch.rand(B, 5, generator=g)
    reward, done = torch.randn(B, generator=g), torch.zeros(B, dtype=torch.bool)
    with pytest.raises(RuntimeError, match="learn\\(\\) needs a transition"):
        net.act_learn(obs, reward, done, None)
    twin.act(obs)
    action, signals = net.act_learn(obs_1, reward, done, None)
    assert torch.equal(action, twin.act(obs_1))
    signals_1 = twin.learn(reward, done, None)
    assert all(torch.equal(signals[k], signals_1[k]) for k in signals_1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_step_arguments_on_another_device_are_copied_to_the_cpu():
    # a CPU network given CUDA tensors (an env on the GPU): C never reads a device pointer
    # (unverified: the machine of the mutation run had no GPU)
    plain, other = _fused_network(), _fused_network()
    obs = torch.rand(B, 5)
    plain.act(obs)
    other.act(obs.cuda())
    reward, done = torch.randn(B), torch.tensor([False, True, False])
    truncated = torch.zeros(B, dtype=torch.bool)
    a, s = plain.act_learn(obs, reward, done, truncated)
    a1, s1 = other.act_learn(obs.cuda(), reward.cuda(), done.cuda(), truncated.cuda())
    assert torch.equal(a, a1) and all(torch.equal(s[k], s1[k]) for k in s)
    with pytest.raises(RuntimeError, match=r"replicas \[2\] were truncated.*final_obs"):
        cut = torch.tensor([False, False, True]).cuda()
        other.act_learn(obs.cuda(), reward.cuda(), done.cuda(), cut)


def test_an_eager_node_after_a_fused_segment_reads_this_steps_outputs():
    # act's steps: eager 'e1', the fused segment of 'q', eager 'cat' (reads q). The torch
    # code's copies of fused outputs were taken once, at 'e1', before q's segment ran, so
    # 'cat' read q's output of the step before (zeros at the first): the network's output
    # was one step late, and the critic over it learned from the wrong features
    def network(kernel):
        nodes = {
            "e1": Wire(QLambda(2, 2, exploration="softmax"), ["obs"]),  # no kernel
            "q": Wire(QLambda(3, 2, init_std=1.0, epsilon=0.5, kernel=kernel), ["obs"]),
            "cat": Wire(Concat(), ["q"]),  # no kernel
            "critic": Wire(TDCritic(kernel=kernel), ["cat"]),
            "out": Wire(BernoulliActor(2, kernel=kernel), ["cat"], critic="critic"),
        }
        # ('e1' acts and learns, eager, before the fused segment; nothing reads it)
        return CoagentNetwork(
            nodes, "out", unused="allow", observation_space=_space(2), batch_size=B, seed=2
        )

    eager, mixed = network("eager"), network("auto")
    assert mixed.kernels() == {
        "e1": "eager", "q": "native", "cat": "eager", "critic": "native", "out": "native",
    }  # fmt: skip
    obs = torch.rand(B, 2) * 2 - 1
    mixed.act(obs)
    assert torch.equal(mixed.nodes["critic"].x_cur[:, :3], mixed.nodes["q"].a_cur.float())
    _same_steps(eager, network("auto"), 2, steps=30, rtol=1e-5)


#: every shipped network config, on a task it is made for (the overrides of each)
SHIPPED_NETWORKS = {
    # eager basis -> fused features -> eager concat -> fused agent
    "generic-cartpole": ["env=cartpole", "network=generic"],
    # the same, to a Gaussian actor and its critic
    "generic-pendulum": ["env=pendulum", "network=generic"],
    # a discrete observation: its one-hot code
    "generic-frozen_lake": ["env=gym", "env.id=FrozenLake-v1", "network=generic"],
    **{
        net: ["env=lidar_room", f"network={net}"]
        for net in (
            "paper_cn",
            "paper_cn_actor_critic",
            "paper_cn_random_features",
            "paper_cn_random_hyperplanes",
        )
    },
}


def _all_eager(cfg):
    """``cfg`` with every unit's ``kernel: eager`` (the network's torch code throughout)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))  # (a copy)
    if cfg.network._target_.endswith("GenericNetwork"):
        for part in ("features", "agent", "primitives", "critic", "actor"):
            cfg.network[part].kernel = "eager"
    else:
        for node in cfg.network.nodes.values():
            if node.module._target_.startswith("coagents.units."):
                node.module.kernel = "eager"
    return cfg


def _same_action(got, expected, step) -> None:
    """Discrete actions equal; a Gaussian actor's to float32 rounding (its weights
    differ in the last bits where the torch code sums in another order)."""
    if got.dtype.is_floating_point:
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4, msg=f"step {step}")
    else:
        assert torch.equal(got, expected), step


@pytest.mark.parametrize("overrides", SHIPPED_NETWORKS.values(), ids=SHIPPED_NETWORKS)
def test_every_shipped_network_runs_on_its_kernels_as_on_its_torch_code(overrides):
    """A shipped network trained on its fused plan as its eager code does, driven through
    its env as the trainer drives it (time-limit cuts with their final observations
    included). The stock tasks' generic network (an eager basis, fused features, an
    eager concat, a fused agent) acted on the features of the step before: its plan
    copied the fused outputs for the torch code once per act, before the features ran."""
    import train as train_script
    from coagents.experiment import build_env, build_learner

    cap = ["trainer.trials=3", "trainer.episode_step_cap=9"]
    (cfg,) = train_script.compose_or_refuse([*overrides, *cap])
    vec = build_env(cfg)
    fused, eager = build_learner(cfg, vec), build_learner(_all_eager(cfg), vec)
    assert "native" in fused.kernels().values()
    assert set(eager.kernels().values()) == {"eager"}
    g = torch.Generator().manual_seed(0)

    def draws():
        return {n: torch.rand(fused.nodes[n].noise_shape(), generator=g) for n in fused._sampled}

    obs = vec.reset(seed=0)
    noise = draws()
    action = fused.act(obs, noise=noise)
    _same_action(action, eager.act(obs, noise=noise), "first")
    cuts = 0
    for step in range(30):
        obs, reward, terminated, truncated, info = vec.step(action)
        cut = truncated if bool(truncated.any()) else None
        final = None if cut is None else info["final_obs"]
        cuts += cut is not None
        kwargs = dict(final_obs=final, noise=draws(), final_noise=draws())
        action = fused.act(obs, **kwargs)
        _same_action(action, eager.act(obs, **kwargs), step)
        signals = fused.learn(reward, terminated, cut)
        expected = eager.learn(reward, terminated, cut)
        assert list(signals) == list(expected)
        for key in expected:
            torch.testing.assert_close(signals[key], expected[key], rtol=1e-4, atol=1e-4)
    assert cuts >= 2  # (the time limit cut episodes: their final values were learned from)


def test_the_shipped_networks_checked_are_every_network_config():
    shipped = {path.stem for path in (ROOT / "conf" / "network").glob("*.yaml")}
    checked = {o.split("=")[1] for given in SHIPPED_NETWORKS.values() for o in given}
    assert shipped <= checked, shipped - checked  # (a new config: add it to SHIPPED_NETWORKS)
