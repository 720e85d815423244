"""The native kernels against the eager torch code they replace, and the noise stream.

Each population is built twice from the same seed, once with
``kernel="eager"`` and once with ``kernel="native"``, and both are fed the
same inputs, uniform draws, rewards, episode ends, credit gates and masks.
On about a third of the steps some replicas are truncated, after a pass at
random final inputs (``act_final``). They must choose the same actions and
keep the same weights and traces up to float rounding: the kernels sum dot
products in another order, so 1e-5 relative (a few hundred float ulps after
tens of steps) is the tolerance; a wrong rule (a missing decay, a trace on
the wrong action) is off by far more.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
from gymnasium import spaces

from coagents import native
from coagents.network import CoagentNetwork
from coagents.node import BuildContext, OutputSpec
from coagents.nodes import Multiplexer
from coagents.noise import UniformNoise
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from tests.helpers import build_node

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler")

B, STEPS = 3, 40


def _pair(make, inputs, seed=5):
    """The same population built with each kernel."""
    eager = build_node(make(kernel="eager"), inputs, batch_size=B, seed=seed)
    fast = build_node(make(kernel="native"), inputs, batch_size=B, seed=seed)
    assert eager._native is None and fast._native is not None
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
        if step % 7 == 0:  # attribute reads see the deferred update applied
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


def test_deferred_update_is_applied_before_every_read():
    unit = build_node(QLambda(4, 2, alpha=0.5, init_std=1.0), 3, batch_size=2)
    x = torch.rand(2, 3)
    unit.act(x)
    unit.act(x)
    before = unit._parameters["weight"].clone()
    unit.learn(torch.ones(2), torch.zeros(2, dtype=torch.bool))
    assert torch.equal(unit._parameters["weight"], before)  # deferred ...
    after = unit.weight.clone()  # ... until read
    assert not torch.equal(after, before)
    for read in (
        lambda: unit.state_dict()["weight"],
        lambda: dict(unit.named_parameters())["weight"],
        lambda: unit.unit_weights().permute(0, 3, 1, 2).reshape(2, 4, 8),
    ):
        unit.act(x)
        unit.learn(torch.ones(2), torch.zeros(2, dtype=torch.bool))
        stored = unit._parameters["weight"].clone()
        assert not torch.equal(read(), stored)  # the read applied the pending update
        assert torch.equal(unit._parameters["weight"], read())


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


def test_kernel_setting_errors_name_the_node():
    with pytest.raises(ValueError, match="kernel must be one of"):
        QLambda(2, 2, kernel="fast")
    unit = QLambda(2, 2, kernel="native")
    with pytest.raises(ValueError, match="node 'feat': kernel='native' but its dtype"):
        unit.build(
            [OutputSpec((3,))],
            BuildContext(1, torch.device("cpu"), torch.float64, torch.Generator(), "feat"),
        )
    with pytest.raises(ValueError, match="kernel='native' but its configuration has no native"):
        build_node(SoftmaxActor(2, 3, kernel="native"), 3, name="policy")
    auto = build_node(QLambda(2, 2, exploration="softmax"), 3)
    assert auto._native is None  # softmax exploration: the eager code, silently


def test_moving_to_float64_falls_back_to_eager():
    unit = build_node(QLambda(3, 2, init_std=1.0), 4, batch_size=2)
    assert unit._native is not None
    x = torch.rand(2, 4)
    unit.act(x)
    unit.act(x)
    unit.learn(torch.ones(2), torch.zeros(2, dtype=torch.bool))  # pending ...
    expected = unit.weight.double()
    unit.double()  # ... applied before the move
    assert unit._native is None
    torch.testing.assert_close(unit.weight, expected)
    unit.act(x.double())


# -- the noise stream ----------------------------------------------------------------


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
        "import torch; from coagents.noise import UniformNoise; from coagents.units import QLambda;"
        "from tests.helpers import build_node;"
        "n = UniformNoise(0, torch.device('cpu'), torch.float32);"
        "u = build_node(QLambda(2, 2), 3);"
        "print(n.source, u._native is None)"
    )
    env = dict(os.environ, COAGENTS_NATIVE="0")
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.split() == ["torch", "True"]


def test_missing_compiler_warns_and_falls_back(tmp_path):
    code = (
        "import warnings, torch; warnings.simplefilter('always');"
        "from coagents.units import QLambda; from tests.helpers import build_node;"
        "u = build_node(QLambda(2, 2), 3); print(u._native is None)"
    )
    env = dict(os.environ, CC="no-such-compiler", COAGENTS_NATIVE_CACHE=str(tmp_path), PATH="")
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip() == "True"
    assert "native kernels unavailable" in out.stderr


def test_native_sigmoid_is_accurate_to_float_precision():
    # state-independent units: p = sigmoid(w), over logits across the whole float range
    lib = native.library()
    w = torch.linspace(-100.0, 100.0, 200_001)
    p, action = torch.empty_like(w), torch.empty(w.shape, dtype=torch.long)
    x, noise = torch.ones(1), torch.full_like(w, 0.5)
    lib.bernoulli_act(1, 1, w.numel(), x.data_ptr(), w.data_ptr(), noise.data_ptr(),
                      p.data_ptr(), action.data_ptr())  # fmt: skip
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
    run_steps(env, net, net.act(env.reset(seed=0)), 5)
    net.learn(torch.zeros(2), torch.zeros(2, dtype=torch.bool), None)  # leaves an update pending
    buffer = io.BytesIO()
    torch.save(net, buffer)
    buffer.seek(0)
    copies = [copy.deepcopy(net), torch.load(buffer, weights_only=False)]
    assert all(c.nodes["features"]._native is net.nodes["features"]._native for c in copies)
    g = torch.Generator().manual_seed(0)
    for _ in range(10):  # all three continue identically
        obs = torch.rand(2, 20, generator=g) * 14
        reward, done = torch.randn(2, generator=g), torch.rand(2, generator=g) < 0.2
        actions = [n.act(obs) for n in (net, *copies)]
        assert all(torch.equal(actions[0], a) for a in actions[1:])
        for n in (net, *copies):
            n.learn(reward, done, None)
