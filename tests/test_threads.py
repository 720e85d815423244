"""Threads are chosen per call from the work (issue 14's thread trap).

One trial's step is small: it must not wake a second thread, on the fused
path (the kernels' pool) or on the eager one (torch's threads), whatever
``torch.set_num_threads`` says; a big step may use the threads it is given.
(That the number of threads never changes a result: tests/test_native.py.)
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from gymnasium import spaces

from coagents import native
from coagents.network import CoagentNetwork, Wire
from coagents.node import Node
from coagents.units import QLambda

ROOT = Path(__file__).resolve().parents[1]


class Probe(Node):
    """Passes its input on and records torch's thread setting while it acts."""

    def build(self, inputs, ctx):
        self._begin_build(ctx)
        self.output = inputs[0]
        self.seen: list[int] = []
        return self.output

    def act(self, x, noise=None):
        self.seen.append(torch.get_num_threads())
        return x

    act_final = act


def _eager_network(batch: int) -> CoagentNetwork:
    nodes = {
        "q": Wire(QLambda(1000, 2, init_std=1.0, tie_break="first", kernel="eager"), ["obs"]),
        "probe": Wire(Probe(), ["q"]),
    }
    return CoagentNetwork(
        nodes, "probe", observation_space=spaces.Box(0.0, 1.0, (20,)), batch_size=batch
    )


@pytest.mark.parametrize("batch, expected", [(1, 1), (32, 2)])
def test_the_eager_step_takes_torch_threads_by_its_work(batch, expected):
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        net = _eager_network(batch)
        net.act(torch.rand(batch, 20))
        for _ in range(3):
            net.act(torch.rand(batch, 20))
            net.learn(torch.zeros(batch), torch.zeros(batch, dtype=torch.bool), None)
            assert torch.get_num_threads() == 2  # the user's setting, restored after each call
        assert net.nodes["probe"].seen == [expected] * 4
    finally:
        torch.set_num_threads(previous)


@pytest.mark.skipif(native.library() is None, reason="no C compiler")
def test_one_trial_never_wakes_a_kernel_thread():
    code = (
        "import torch; torch.set_num_threads(4)\n"
        "from coagents import native; from coagents.bench import paper_setup, run_steps\n"
        "env, net = paper_setup(1, 'cpu'); run_steps(env, net, net.act(env.reset(seed=0)), 30)\n"
        "one = native.kernels().pool_workers()\n"
        "env, net = paper_setup(12, 'cpu'); run_steps(env, net, net.act(env.reset(seed=0)), 5)\n"
        "print(one, native.kernels().pool_workers())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert out.returncode == 0, out.stderr
    one, twelve = map(int, out.stdout.split())
    assert one == 0  # one trial: the calling thread alone
    assert twelve >= 1  # twelve trials: the pool's workers take part


def test_torch_threads_only_lowers_and_always_restores():
    from coagents.threads import TorchThreads

    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with TorchThreads(1):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with TorchThreads(None), TorchThreads(4):  # left alone; never raised
            assert torch.get_num_threads() == 2
        with pytest.raises(KeyError), TorchThreads(1):
            raise KeyError
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(previous)


@pytest.mark.skipif(native.library() is None, reason="no C compiler")
def test_the_fused_step_hands_back_its_own_copies_made_in_c(monkeypatch):
    """act_learn's action and TD errors are copied by the plan's last op, in C on the
    kernels' threads (no torch copy, which would wake torch's OpenMP threads onto the
    pool's cores: coagents.threads), into new tensors every call: the caller may keep
    them (their values stay), and they hold the plan's values of that call."""
    from coagents.bench import paper_setup, run_steps

    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        env, net = paper_setup(3, "cpu")
        action = run_steps(env, net, net.act(env.reset(seed=0)), 2)
        plan = net._fused()
        assert plan is not None and plan.both is not None
        clone, kept = torch.Tensor.clone, []

        def no_clone(tensor, *args, **kwargs):
            raise AssertionError("act_learn copied with torch")

        for _ in range(2):
            obs, reward, terminated, truncated, _ = env.step(action)
            monkeypatch.setattr(torch.Tensor, "clone", no_clone)
            action, signals = net.act_learn(obs, reward, terminated, truncated)
            monkeypatch.undo()
            assert torch.equal(action, plan.output)  # this call's values
            for name, delta in plan.fused_signals:
                assert torch.equal(signals[name], delta), name
            kept.append((action, signals, clone(action), {k: clone(v) for k, v in signals.items()}))
        buffers = {plan.output.data_ptr(), *(d.data_ptr() for _, d in plan.fused_signals)}
        first, second = kept
        for action, signals, action_then, signals_then in kept:
            assert torch.equal(action, action_then)  # kept: not overwritten by the next call
            for name, delta in signals.items():
                assert torch.equal(delta, signals_then[name]), name
            pointers = [action.data_ptr(), *(v.data_ptr() for v in signals.values())]
            assert not buffers & set(pointers)
        assert first[0].data_ptr() != second[0].data_ptr()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(previous)
