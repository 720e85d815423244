"""What reaches the C kernels and the C room step: only memory that holds what the caller means.

C reads and writes raw pointers, so every kind of tensor a caller can hand over
is checked here against the eager code (or the torch room step), which must
agree, or fail with a clear error, never crash or compute from other memory:

- a tensor whose memory does not hold its values (a wrapper subclass without
  storage, a ZeroTensor, a lazily negated view);
- a node tensor whose storage is freed under the plan (``t.data = x``), the
  memory handed to a new tensor at the same address;
- observations of a discrete space (int64 where C reads them);
- a multiplexer's selector out of range (C indexes memory with it);
- a default dtype or device set by the caller (``torch.set_default_dtype``,
  ``with torch.device(...)``) while the plan or the room allocates;
- networks without stochastic nodes, nodes in greedy mode on their own,
  integer episode flags, and plain ``pickle`` round trips.
"""

from __future__ import annotations

import ast
import copy
import pickle

import pytest
import torch
from gymnasium import spaces

from coagents import native
from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Multiplexer
from coagents.units import BernoulliActor, QLambda, SoftmaxActor, TDCritic
from tests.helpers import ROOT

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler")

B = 3


class _Wrapper(torch.Tensor):
    """A wrapper subclass (as torch's own tests build them): no storage of its own, its
    values those of the tensor it wraps; its data pointer is null."""

    @staticmethod
    def __new__(cls, inner):
        return torch.Tensor._make_wrapper_subclass(cls, inner.shape, dtype=inner.dtype)

    def __init__(self, inner):
        self.inner = inner

    @classmethod
    def __torch_dispatch__(cls, func, types, args=(), kwargs=None):
        unwrap = lambda t: t.inner if isinstance(t, _Wrapper) else t  # noqa: E731
        args = torch.utils._pytree.tree_map(unwrap, args)
        kwargs = torch.utils._pytree.tree_map(unwrap, kwargs or {})
        return func(*args, **kwargs)  # (results come back as plain tensors)


def _negated(t: torch.Tensor) -> torch.Tensor:
    """A view equal to ``t`` whose memory holds ``-t`` (the negation bit set)."""
    view = torch._neg_view(-t.clone())
    assert view.is_neg() and torch.equal(view, t)
    return view


def _odd_kinds(t: torch.Tensor) -> dict:
    """``t`` as each kind of tensor whose memory is not simply its values (a bool
    tensor has no negated views)."""
    kinds = {"wrapper": _Wrapper(t.clone())}
    if t.dtype is not torch.bool:
        kinds["negated"] = _negated(t)
    if not t.any():
        kinds["zerotensor"] = torch._efficientzerotensor(t.shape, dtype=t.dtype)
    return kinds


def _network(kernel: str, *, stochastic=True, obs_space=None, mux_on_obs=False):
    """A small network of every fused kind (or, ``stochastic=False``, without draws)."""
    obs_space = obs_space or spaces.Box(-1.0, 1.0, (5,))
    if mux_on_obs:  # the observation selects which of two populations acts
        nodes = {
            "a": Wire(QLambda(4, 2, kernel=kernel), ["obs"]),
            "b": Wire(QLambda(4, 2, kernel=kernel), ["obs"]),
            "out": Wire(Multiplexer(), ["obs", "a", "b"]),
        }
        return CoagentNetwork(nodes, "out", observation_space=obs_space, batch_size=B, seed=1)
    if not stochastic:
        nodes = {
            "lidar": Wire(BasisNode("identity", low=-1.0, high=1.0), ["obs"]),
            "critic": Wire(TDCritic(kernel=kernel), ["lidar"]),
        }
        return CoagentNetwork(  # (a critic that learns beside the output, read by nothing)
            nodes, "lidar", unused="allow", observation_space=obs_space, batch_size=B, seed=1
        )
    nodes = {
        "f": Wire(QLambda(20, 2, init_std=1.0, tie_break="first", kernel=kernel), ["obs"]),
        "critic": Wire(TDCritic(normalize_step=True, kernel=kernel), ["f"]),
        "agent": Wire(QLambda(1, 4, normalize_step=True, kernel=kernel), ["f"]),
        "prims": Wire(BernoulliActor((4, 5), state_independent=True, kernel=kernel),
                      critic="critic"),
        "out": Wire(Multiplexer(), ["agent", "prims"]),
    }  # fmt: skip
    return CoagentNetwork(nodes, "out", observation_space=obs_space, batch_size=B, seed=1)


def _pair(**kwargs):
    eager, fused = _network("eager", **kwargs), _network("auto", **kwargs)
    assert set(eager.kernels().values()) == {"eager"}
    assert "native" in fused.kernels().values()
    return eager, fused


def _inputs(steps: int, d: int = 5, seed: int = 2):
    g = torch.Generator().manual_seed(seed)
    for step in range(steps):
        obs = torch.rand(B, d, generator=g) * 2 - 1
        reward, done = torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.2
        yield step, obs, reward, done


def _assert_same_state(a, b):
    for key, value in a.state_dict().items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(b.state_dict()[key], value, rtol=1e-5, atol=1e-6, msg=key)


# -- tensors whose memory is not their values ----------------------------------------------


@pytest.mark.parametrize("argument", ["obs", "reward", "terminated"])
def test_tensors_whose_memory_is_not_their_values_give_the_eager_result(argument):
    eager, fused = _pair()
    for step, obs, reward, done in _inputs(12):
        given = {"obs": obs, "reward": reward, "terminated": done}
        odd = dict(given)
        if step and step % 2:  # every other step: the argument as a tensor of another kind
            kinds = list(_odd_kinds(given[argument]).values())
            odd[argument] = kinds[step // 2 % len(kinds)]
        if step == 0:
            assert torch.equal(eager.act(obs), fused.act(odd["obs"]))
            continue
        a, sa = eager.act_learn(obs, reward, done, None)
        b, sb = fused.act_learn(odd["obs"], odd["reward"], odd["terminated"], None)
        assert torch.equal(a, b), step
        for key in sa:
            torch.testing.assert_close(sb[key], sa[key], rtol=1e-5, atol=1e-6)
    _assert_same_state(eager, fused)


def test_a_zero_tensor_for_the_episode_flags_gives_the_eager_result():
    eager, fused = _pair()
    zeros = torch._efficientzerotensor((B,), dtype=torch.bool)
    for step, obs, reward, _ in _inputs(6):
        if step == 0:
            eager.act(obs), fused.act(obs)
            continue
        a, sa = eager.act_learn(obs, reward, torch.zeros(B, dtype=torch.bool), None)
        b, sb = fused.act_learn(obs, reward, zeros, zeros)
        assert torch.equal(a, b)
    _assert_same_state(eager, fused)


def test_a_node_tensor_without_storage_is_refused_when_the_plan_binds():
    _, fused = _pair()
    fused.act(torch.zeros(B, 5))
    state = fused.state_dict()
    state["nodes.critic.trace"] = _Wrapper(state["nodes.critic.trace"].clone())
    fused.load_state_dict(state, assign=True)
    with pytest.raises(RuntimeError, match="node 'critic': 'trace' must be .*without storage"):
        fused.act(torch.zeros(B, 5))


def test_the_room_step_reads_actions_of_every_kind_as_their_values():
    from envs.batched_room import BatchedLidarRoom

    rooms = [BatchedLidarRoom(num_envs=2, backend="native", max_episode_steps=30) for _ in "ab"]
    for room in rooms:
        room.reset(seed=3)
    g = torch.Generator().manual_seed(0)
    for step in range(20):
        actions = (torch.rand(2, 50, generator=g) < 0.5).long()
        given = [actions, _Wrapper(actions.clone()), _negated(actions)][step % 3]
        if step % 7 == 6:
            actions = torch.zeros(2, 50, dtype=torch.long)
            given = torch._efficientzerotensor((2, 50), dtype=torch.long)
        want, got = rooms[0].step(actions), rooms[1].step(given)
        for w, v in zip(want[:4], got[:4], strict=True):
            assert torch.equal(w, v), step


def test_a_reset_mask_of_any_kind_is_the_rooms_own_copy():
    from envs.batched_room import BatchedLidarRoom

    room = BatchedLidarRoom(num_envs=3, backend="native")
    room.reset(seed=1)
    start = room.positions
    mask = torch.tensor([True, False, True])
    room.reset(options={"reset_mask": _Wrapper(mask.clone())})
    moved = (room.positions != start).any(1)
    assert moved.tolist() == [True, False, True]
    for given in (_Wrapper(mask.clone()), mask.clone()):  # (the rooms restart at the next step)
        room.set_state({"needs_reset": given})
        given.fill_(False)  # the caller's tensor, changed afterwards: not the env's
        before = room.positions
        room.step(torch.zeros(3, 50, dtype=torch.long))
        assert (room.positions != before).any(1).tolist() == [True, False, True]


# -- storage freed under the plan -----------------------------------------------------------


def test_a_freed_storage_is_never_reused_while_the_plan_may_write_it():
    from coagents.bench import paper_setup

    env, net = paper_setup(2, "cpu")
    action = net.act(env.reset(seed=0))
    obs, r, t, tr, _ = env.step(action)
    net.act_learn(obs, r, t, tr)
    trace = net.nodes["critic"].trace  # [2, 1001] float32
    old = trace.data_ptr()
    trace.data = torch.empty(0)  # its storage freed (were the plan not holding it) ...
    fresh = [torch.zeros(2, 900) for _ in range(64)]  # ... and handed to one of these
    assert all(f.data_ptr() != old for f in fresh)
    trace.data = fresh[0]
    assert not net.__dict__["_plan"].valid()
    with pytest.raises(RuntimeError, match="'trace' must be a contiguous CPU torch.float32"):
        net.act_learn(*env.step(action)[:4])


# -- discrete observations and selectors ----------------------------------------------------


@pytest.mark.parametrize("as_float", [False, True], ids=["int64", "float32 (as the trainer)"])
def test_discrete_observations_reach_the_kernels_as_integers(as_float):
    space = spaces.MultiBinary(6)
    nets = [CoagentNetwork({"q": Wire(QLambda(4, 3, kernel=k), ["obs"]),
                            "critic": Wire(TDCritic(kernel=k), ["obs"])},
                           "q", unused="allow",  # (the critic: read by nothing)
                           observation_space=space, batch_size=B, seed=0)
            for k in ("eager", "auto")]  # fmt: skip
    assert nets[1].kernels() == {"q": "native", "critic": "native"}
    g = torch.Generator().manual_seed(0)
    for step in range(10):
        obs = (torch.rand(B, 6, generator=g) < 0.5).long()
        given = obs.float() if as_float else obs
        assert torch.equal(nets[0].act(obs), nets[1].act(given)), step
        assert torch.equal(nets[0].nodes["q"].x_cur, nets[1].nodes["q"].x_cur)
        if step:
            reward = torch.randn(B, generator=g)
            done = torch.zeros(B, dtype=torch.bool)
            torch.testing.assert_close(
                nets[1].learn(reward, done, None)["critic"],
                nets[0].learn(reward, done, None)["critic"],
            )


def test_a_selector_out_of_range_raises_as_eager_indexing_does():
    eager, fused = _pair(obs_space=spaces.Discrete(2), mux_on_obs=True)
    obs = torch.tensor([[1], [0], [1]])
    assert torch.equal(eager.act(obs), fused.act(obs))
    for wrapped in ([[-1], [0], [-2]], [[1], [-1], [0]]):  # (torch indexing: from the end)
        assert torch.equal(eager.act(torch.tensor(wrapped)), fused.act(torch.tensor(wrapped)))
    for bad in ([[1], [2], [0]], [[-3], [0], [0]], [[1000000], [0], [0]]):
        with pytest.raises(IndexError):
            eager.act(torch.tensor(bad))
        with pytest.raises(IndexError, match=r"'obs' selects a multiplexer's source: .*\[0, 2\)"):
            fused.act(torch.tensor(bad))  # (before any node acts; eager fails midway)
    twin = copy.deepcopy(fused)
    assert torch.equal(twin.act(obs), fused.act(obs.float()))  # (float, as the trainer's)


# -- what the caller set as torch's defaults ------------------------------------------------


def _room_and_net():
    from coagents.bench import paper_setup

    env, net = paper_setup(2, "cpu")
    action = net.act(env.reset(seed=0))
    env.env.generator.manual_seed(5)  # (the rooms' noise: the twin's is seeded alike)
    return env, net, action


def _steps(env, net, action, n=8):
    out = []
    for _ in range(n):
        obs, reward, terminated, truncated, _ = env.step(action)
        action, signals = net.act_learn(obs, reward, terminated, truncated)
        out.append((obs, reward, terminated, truncated, action, *signals.values()))
    return out


@pytest.mark.parametrize("ambient", ["default dtype float64", "default device meta"])
def test_defaults_the_caller_set_never_change_what_c_reads_or_writes(ambient):
    env, net, action = _room_and_net()
    twin_env, twin, _ = _room_and_net()
    twin = copy.deepcopy(twin)  # (the copy binds its plan anew, under the defaults set below)
    want = _steps(env, net, action)
    if ambient == "default dtype float64":
        torch.set_default_dtype(torch.float64)
        try:
            got = _steps(twin_env, twin, action)
        finally:
            torch.set_default_dtype(torch.float32)
    else:
        with torch.device("meta"):
            got = _steps(twin_env, twin, action)
    for step, (w, v) in enumerate(zip(want, got, strict=True)):
        for a, b in zip(w, v, strict=True):
            assert a.dtype == b.dtype and a.device == b.device, step
            assert torch.equal(a, b), step


def test_every_tensor_allocated_for_c_names_its_dtype_and_device():
    """The files that hand memory to C allocate nothing by torch's defaults (a static
    check of every factory call; ``*_like`` calls follow their template)."""
    factories = {"zeros", "ones", "empty", "full", "rand", "randn", "randint", "arange",
                 "tensor", "empty_strided"}  # fmt: skip
    files = ["coagents/native/fused.py", "coagents/native/bindings.py", "coagents/noise.py",
             "envs/native_room.py"]  # fmt: skip
    missing = []
    for name in files:
        tree = ast.parse((ROOT / name).read_text())
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in factories
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "torch"
            ):
                keys = {k.arg for k in node.keywords}
                if not {"dtype", "device"} <= keys:
                    missing.append(f"{name}:{node.lineno} torch.{node.func.attr}")
    assert not missing, missing


# -- networks and modes the plan must follow ------------------------------------------------


def test_a_network_without_draws_fuses_and_matches_eager():
    eager, fused = _pair(stochastic=False)
    assert fused.kernels() == {"lidar": "native", "critic": "native"}
    for step, obs, reward, done in _inputs(10):
        if step == 0:
            assert torch.equal(eager.act(obs), fused.act(obs))
            continue
        a, sa = eager.act_learn(obs, reward, done, None, noise={})
        b, sb = fused.act_learn(obs, reward, done, None, noise={})  # (given draws: none)
        torch.testing.assert_close(b, a)
        torch.testing.assert_close(sb["critic"], sa["critic"], rtol=1e-5, atol=1e-6)
    _assert_same_state(eager, fused)


def test_a_node_in_greedy_mode_alone_runs_as_it_does_without_kernels():
    eager, fused = _pair()
    for net in (eager, fused):
        net.nodes["agent"].eval()
    for step, obs, reward, done in _inputs(4):
        assert torch.equal(eager.act(obs), fused.act(obs)), step
        if step:
            errors = []
            for net in (eager, fused):
                with pytest.raises(RuntimeError, match="greedy") as error:
                    net.learn(reward, done, None)
                errors.append(str(error.value))
            assert errors[0] == errors[1]
    _assert_same_state(eager, fused)


@pytest.mark.parametrize("dtype", [torch.int32, torch.uint8, torch.float32])
@pytest.mark.parametrize("kernel", ["eager", "auto"])
def test_integer_episode_flags_count_as_set_where_nonzero(dtype, kernel):
    flagged, booled = _network(kernel), _network(kernel)
    for step, obs, reward, done in _inputs(15):
        assert torch.equal(flagged.act(obs), booled.act(obs)), step
        if step:
            trunc = torch.zeros(B, dtype=torch.bool)
            sa = booled.learn(reward, done, trunc, mask=~trunc)
            sb = flagged.learn(reward, done.to(dtype) * 3 // 3, trunc.to(dtype),
                               mask=(~trunc).to(dtype))  # fmt: skip
            for key in sa:
                assert torch.equal(sa[key], sb[key]), (step, key)
    _assert_same_state(booled, flagged)


@pytest.mark.parametrize("kernel", ["eager", "auto"])
def test_a_plainly_pickled_network_continues_as_the_original(kernel):
    net = _network(kernel)
    steps = list(_inputs(20))
    for step, obs, reward, done in steps[:5]:
        net.act(obs)
        if step:
            net.learn(reward, done, None)
    twin = pickle.loads(pickle.dumps(net))
    for step, obs, reward, done in steps[5:]:
        assert torch.equal(net.act(obs), twin.act(obs)), step
        sa, sb = net.learn(reward, done, None), twin.learn(reward, done, None)
        for key in sa:
            assert torch.equal(sa[key], sb[key]), (step, key)
    _assert_same_state(net, twin)


def test_an_observation_without_values_is_refused_by_name():
    nodes = {
        "f": Wire(QLambda(6, 2), ["obs"]),
        "critic": Wire(TDCritic(), ["f"]),
        "agent": Wire(SoftmaxActor(1, 3), ["f"], critic="critic"),
    }
    net = CoagentNetwork(nodes, "agent", observation_space=spaces.Box(-1.0, 1.0, (5,)),
                         batch_size=B, seed=0)  # fmt: skip
    assert net.kernels()["agent"] == "eager" and net.kernels()["f"] == "native"
    with pytest.raises(TypeError, match="obs is a meta tensor"):
        net.act(torch.empty(B, 5, device="meta"))
