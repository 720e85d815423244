"""What a network and its units accept per call, on both paths (native and eager).

Each check here was found missing on the eager path by a review against the
fused plan's checks: a wrong input width written into the input vectors,
given draws broadcast or ignored, learn's arguments broadcast, a transition
learned twice, a normalised step divided by zero, inputs that pull the
weights into autograd.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from gymnasium import spaces

from coagents import BernoulliActor, CoagentNetwork, QLambda, TDCritic, Wire
from tests.helpers import build_node

pytestmark = pytest.mark.usefixtures("both_kernels", "single_threaded_torch")

B = 3


def _network(d: int = 2, **critic):
    nodes = {
        "q": Wire(QLambda(2, 3, init_std=0.5), ["obs"]),
        "critic": Wire(TDCritic(**critic), ["obs"]),
        "prims": Wire(BernoulliActor(4), ["q"], critic="critic"),
    }
    space = spaces.Box(-1.0, 1.0, (d,))
    return CoagentNetwork(nodes, "prims", observation_space=space, batch_size=B, seed=0)


@pytest.mark.parametrize("width", [1, 3])
def test_an_observation_of_another_width_is_refused_in_training_and_greedy_mode(width):
    # (the eager path once wrote a 3-wide obs over the bias entry, and a 1-wide one left
    # the last step's second entry in place)
    net = _network()
    net.act(torch.zeros(B, 2))
    with pytest.raises(ValueError, match=rf"obs must be \[3, 2\].*got \(3, {width}\)"):
        net.act(torch.zeros(B, width))
    with pytest.raises(ValueError, match=r"obs must be \[3, 2\]"):
        net.eval().act(torch.zeros(B, width))


def test_a_unit_alone_refuses_inputs_of_another_width():
    unit = build_node(TDCritic(), 2, batch_size=2)
    unit.act(torch.zeros(2, 2))
    with pytest.raises(ValueError, match=r"inputs hold 3 values per replica.*built for 2"):
        unit.act(torch.zeros(2, 3))


def test_a_numpy_observation_acts_as_its_tensor():
    obs = np.linspace(-1, 1, 2 * B, dtype=np.float32).reshape(B, 2)
    a, b = _network(), _network()
    assert torch.equal(a.act(obs), b.act(torch.from_numpy(obs)))


def test_given_draws_are_checked_by_name_and_size_and_may_come_flat():
    net = _network()
    shape = net.nodes["q"].noise_shape()  # [B, 2, 1 + 3]: explore, then tie-breaks
    with pytest.raises(ValueError, match=r"\['qq'\] draw nothing.*\['prims', 'q'\]"):
        net.act(torch.zeros(B, 2), noise={"qq": torch.zeros(shape)})
    with pytest.raises(ValueError, match=r"noise\['q'\] must hold 24 draws.*\(3, 2, 4\)"):
        net.act(torch.zeros(B, 2), noise={"q": torch.zeros(B, 2, 2)})
    # (a flat tensor of the right size is the shaped one: the same actions)
    draws = torch.rand(shape, generator=torch.Generator().manual_seed(1))
    twin = _network()
    obs = torch.rand(B, 2, generator=torch.Generator().manual_seed(2))
    assert torch.equal(
        net.act(obs, noise={"q": draws.flatten()}), twin.act(obs, noise={"q": draws})
    )
    assert torch.equal(net.nodes["q"].a_cur, twin.nodes["q"].a_cur)


@pytest.mark.parametrize("argument", ["reward", "terminated", "mask"])
def test_learn_arguments_of_another_size_are_refused_by_name(argument):
    net = _network()
    net.act(torch.zeros(B, 2))
    net.act(torch.zeros(B, 2))
    args = dict(reward=torch.ones(B), terminated=torch.zeros(B, dtype=torch.bool), mask=None)
    args[argument] = torch.ones(B - 1, dtype=torch.float32 if argument == "reward" else torch.bool)
    with pytest.raises(ValueError, match=rf"learn\(\): {argument} must have shape \(3,\)"):
        net.learn(args["reward"], args["terminated"], None, mask=args["mask"])


def test_a_transition_is_learned_once():
    # (a second learn once re-applied it: a Q unit's cached TD error again, the APCA count
    # advanced twice)
    net = _network()
    obs, reward, done = torch.zeros(B, 2), torch.ones(B), torch.zeros(B, dtype=torch.bool)
    net.act(obs)
    net.act(obs)
    net.learn(reward, done, None)
    with pytest.raises(RuntimeError, match="already applied the transition"):
        net.learn(reward, done, None)
    net.act(obs)
    net.learn(reward, done, None)  # (a new transition: fine)
    net.act_learn(obs, reward, done, None)
    with pytest.raises(RuntimeError, match="already applied the transition"):
        net.learn(reward, done, None)


def test_a_normalised_step_at_an_all_zero_input_is_no_step():
    """TDCritic(alpha=0.1, gamma=0.9, lam=0.9, bias=False, normalize_step=True), inputs
    x0 = [1, 0], x1 = [0, 0], x2 = [1, 0], reward 1, accumulating traces (by hand):

    - x0 -> x1: delta = 1 + 0.9 * 0 - 0 = 1, |x0|^2 = 1: w = 0.1 * 1 * [1, 0] = [0.1, 0],
      z = 0.81 * [1, 0];
    - x1 -> x2: delta = 1 + 0.9 * w.x2 - w.x1 = 1.09, |x1|^2 = 0: no step, w = [0.1, 0]
      (the old clamp to 1e-12 gave w[0] = 0.1 + 0.81 * 1.09e11); z = 0.81 * 0.81 * [1, 0].
    """
    nodes = {"critic": Wire(TDCritic(alpha=0.1, gamma=0.9, lam=0.9, bias=False,
                                     normalize_step=True), ["obs"])}  # fmt: skip
    net = CoagentNetwork(nodes, "critic", observation_space=spaces.Box(0.0, 1.0, (2,)), seed=0)
    reward, done = torch.ones(1), torch.zeros(1, dtype=torch.bool)
    net.act(torch.tensor([[1.0, 0.0]]))
    net.act(torch.tensor([[0.0, 0.0]]))
    delta = net.learn(reward, done, None)["critic"]
    torch.testing.assert_close(delta, torch.tensor([1.0]))
    net.act(torch.tensor([[1.0, 0.0]]))
    delta = net.learn(reward, done, None)["critic"]
    critic = net.nodes["critic"]
    torch.testing.assert_close(delta, torch.tensor([1.09]))
    torch.testing.assert_close(critic.weight, torch.tensor([[0.1, 0.0]]))
    torch.testing.assert_close(critic.trace, torch.tensor([[0.6561, 0.0]]))


def test_a_q_unit_takes_no_normalised_step_at_an_all_zero_input():
    nodes = {"q": Wire(QLambda(2, 2, bias=False, normalize_step=True, init_std=0.5), ["obs"])}
    net = CoagentNetwork(nodes, "q", observation_space=spaces.Box(0.0, 1.0, (3,)), seed=0)
    reward, done = torch.ones(1), torch.zeros(1, dtype=torch.bool)
    net.act(torch.tensor([[1.0, 0.0, 1.0]]))
    net.act(torch.zeros(1, 3))
    net.learn(reward, done, None)  # (from a nonzero input: a step)
    before = net.nodes["q"].weight.clone()
    net.act(torch.tensor([[0.0, 1.0, 0.0]]))
    net.learn(reward, done, None)  # (from the all-zero input: none)
    assert torch.equal(net.nodes["q"].weight, before)


def test_a_unit_alone_keeps_its_tensors_out_of_autograd():
    unit = build_node(TDCritic(), 2, batch_size=2)
    done = torch.zeros(2, dtype=torch.bool)
    for _ in range(3):
        unit.act(torch.rand(2, 2).requires_grad_())
        unit.act(torch.rand(2, 2).requires_grad_())
        unit.learn(torch.ones(2), done, None)
    for name, tensor in [*unit.named_parameters(), *unit.named_buffers()]:
        assert not tensor.requires_grad and tensor.grad_fn is None, name
    copy.deepcopy(unit.__dict__.get("node", unit))  # (a tensor with history cannot be copied)


def test_a_move_to_the_meta_device_is_refused_before_anything_moves():
    net = _network()
    with pytest.raises(ValueError, match="cannot move to the meta device.*nothing was moved"):
        net.to("meta")
    assert all(t.device.type == "cpu" for t in [*net.parameters(), *net.buffers()])
    net.act(torch.zeros(B, 2))  # (still whole)


def test_whether_the_latest_transition_was_learned_is_part_of_the_state():
    # (it lived outside the state: a trial taken out, or a state loaded into a fresh network,
    # learned the transition again; a state from before the learn loaded back was refused)
    obs, reward, done = torch.zeros(B, 2), torch.ones(B), torch.zeros(B, dtype=torch.bool)
    net = _network()
    net.act(obs)
    net.act(obs)
    before = copy.deepcopy(net.state_dict())
    net.learn(reward, done, None)
    after = net.state_dict()
    for learned in (net.select_trials([1]), _network()):
        if learned.batch_size == B:
            learned.load_state_dict(after)
        with pytest.raises(RuntimeError, match="already applied the transition"):
            learned.learn(reward[: learned.batch_size], done[: learned.batch_size], None)
    net.load_state_dict(before)  # (the transition not learned yet: it learns)
    net.learn(reward, done, None)


def test_learn_arguments_as_lists_are_read_alike_on_both_paths():
    obs = torch.zeros(B, 2)
    nets = [_network(), _network()]
    for net in nets:
        net.act(obs)
        net.act(obs)
    a = nets[0].learn([1.0, 0.0, -1.0], [False, True, False], None)
    b = nets[1].learn(torch.tensor([1.0, 0.0, -1.0]), torch.tensor([False, True, False]), None)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
