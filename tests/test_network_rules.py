"""The network's own rules, computed by hand: credit gating by the multiplexer, APCA's turns,
and one network step as every node's local rule.

The networks are tiny (one observation, zero initial weights, a critic with
``alpha = 0`` whose TD error is then the reward), and every draw is given,
so each expected weight and trace below is a few lines of arithmetic.
"""

from __future__ import annotations

import pytest
import torch
from gymnasium import spaces

from coagents.network import CoagentNetwork, Wire
from coagents.nodes import Multiplexer
from coagents.units import BernoulliActor, QLambda, TDCritic

pytestmark = pytest.mark.usefixtures("both_kernels")  # native and eager paths

F = torch.tensor
OBS = spaces.Box(0.0, 1.0, (1,))
X = F([[0.5]])  # the observation at every step
NO = F([False])


def close(actual, expected):
    torch.testing.assert_close(
        actual, torch.as_tensor(expected, dtype=actual.dtype), atol=1e-6, rtol=0
    )


def critic():
    """Zero weights that never change: its TD error is the reward."""
    return TDCritic(alpha=0.0, gamma=0.9, lam=0.0)


def primitives(shape):
    # state-independent Bernoulli units from zero weights: p = 1/2, score a - 1/2
    return BernoulliActor(shape, alpha=0.5, gamma=0.9, lam=0.5, state_independent=True)


def selector():
    # epsilon = 1: the selection is floor(2 u) of the given draw u (0.25 -> 0, 0.75 -> 1)
    return QLambda(1, 2, alpha=0.0, epsilon=1.0, tie_break="first")


def choose(k):
    return F([[[0.25 if k == 0 else 0.75]]])


FIRE = 0.1  # a draw below p = 1/2: the unit fires (1)
REST = 0.9  # above: it does not (0)


def grouped_network():
    """The paper's wiring: one population of 2 primitives x 3 units behind a multiplexer."""
    nodes = {
        "critic": Wire(critic(), ["obs"]),
        "agent": Wire(selector(), ["obs"]),
        "primitives": Wire(primitives((2, 3)), [], critic="critic"),
        "action": Wire(Multiplexer(), ["agent", "primitives"]),
    }
    return CoagentNetwork(nodes, "action", observation_space=OBS, batch_size=1)


def separate_network():
    """The other wiring: two populations of 3 units as separate multiplexer sources."""
    nodes = {
        "critic": Wire(critic(), ["obs"]),
        "agent": Wire(selector(), ["obs"]),
        "p0": Wire(primitives(3), [], critic="critic"),
        "p1": Wire(primitives(3), [], critic="critic"),
        "action": Wire(Multiplexer(), ["agent", "p0", "p1"]),
    }
    return CoagentNetwork(nodes, "action", observation_space=OBS, batch_size=1)


@pytest.mark.parametrize("wiring", ["grouped", "separate"])
def test_the_multiplexer_credits_the_primitive_that_acted_at_s_not_the_one_chosen_at_s_next(
    wiring,
):
    net = grouped_network() if wiring == "grouped" else separate_network()

    def act(k, draws0, draws1):
        if wiring == "grouped":
            noise = {"agent": choose(k), "primitives": F([draws0 + draws1])}
        else:
            noise = {"agent": choose(k), "p0": F([draws0]), "p1": F([draws1])}
        return net.act(X, noise=noise)

    def weights_and_traces(g):
        if wiring == "grouped":
            node = net.nodes["primitives"]
            return node.weight.view(2, 3)[g], node.trace.view(2, 3)[g]
        node = net.nodes[f"p{g}"]
        return node.weight.view(3), node.trace.view(3)

    # s0: primitive 0 is selected and fires [1, 0, 1]; s1: primitive 1 is selected
    out = act(0, [FIRE, REST, FIRE], [REST, REST, REST])
    assert out.tolist() == [[1, 0, 1]]
    out = act(1, [REST, REST, REST], [REST, REST, REST])
    assert out.tolist() == [[0, 0, 0]]
    net.learn(F([1.0]), NO, None)  # delta = 1
    # only primitive 0 acted at s0: its score a - p = [0.5, -0.5, 0.5] enters its trace;
    # w += alpha * delta * z = 0.5 z; z *= gamma * lambda = 0.45. Primitive 1: untouched.
    w0, z0 = weights_and_traces(0)
    close(w0, [0.25, -0.25, 0.25])
    close(z0, [0.225, -0.225, 0.225])
    w1, z1 = weights_and_traces(1)
    close(w1, [0.0, 0.0, 0.0])
    close(z1, [0.0, 0.0, 0.0])

    # s2: primitive 0 selected again. The transition s1 -> s2 credits primitive 1 (it
    # acted at s1 with [0, 0, 0], drawn at p = 1/2): score [-0.5] * 3. Primitive 0 adds no
    # score but its trace still carries the earlier credit: w0 += 0.5 * 1 * z0.
    act(0, [REST, REST, REST], [REST, REST, REST])
    net.learn(F([1.0]), NO, None)
    w0, z0 = weights_and_traces(0)
    close(w0, [0.25 + 0.1125, -0.25 - 0.1125, 0.25 + 0.1125])
    close(z0, [0.10125, -0.10125, 0.10125])
    w1, z1 = weights_and_traces(1)
    close(w1, [-0.25, -0.25, -0.25])
    close(z1, [-0.225, -0.225, -0.225])


def apca_network(k=1):
    """Two groups of one Bernoulli unit each, taking turns by APCA(k)."""
    unit = dict(alpha=1.0, gamma=1.0, lam=1.0, state_independent=True)
    nodes = {
        "critic": Wire(TDCritic(alpha=0.0, gamma=1.0, lam=0.0), ["obs"]),
        "a": Wire(BernoulliActor(1, **unit), [], critic="critic"),
        "b": Wire(BernoulliActor(1, **unit), [], critic="critic"),
    }
    apca = {"k": k, "groups": [["a"], ["b"]]}
    # (b learns in its turns but does not act: the output is a's)
    return CoagentNetwork(
        nodes, "a", apca=apca, unused="allow", observation_space=OBS, batch_size=1
    )


def test_apca_clears_a_groups_traces_when_its_turn_begins():
    net = apca_network()
    a, b = net.nodes["a"], net.nodes["b"]

    def act(draw_a, draw_b):
        net.act(X, noise={"a": F([[draw_a]]), "b": F([[draw_b]])})

    # gamma = lambda = 1: traces would carry everything from one turn to the next.
    # Both units start at p = 1/2; delta = the reward.
    act(FIRE, FIRE)  # s0: a = 1, b = 1
    act(FIRE, FIRE)  # s1: a = 1, b = 1
    net.learn(F([0.0]), NO, None)  # count 0: a's turn; z_a = 1 - 1/2 = 0.5, w_a += 0
    close(a.trace, [[[0.5]]])
    close(a.weight, [[[0.0]]])
    act(FIRE, REST)  # s2: a = 1, b = 0
    net.learn(F([0.0]), NO, None)  # count 1: b's turn (score of its s1 action: 0.5)
    close(b.trace, [[[0.5]]])
    close(a.trace, [[[0.5]]])  # a paused: its trace waits
    act(REST, REST)  # s3
    net.learn(F([1.0]), NO, None)  # count 2: a's turn begins: z_a cleared, then its s2 score
    # z_a = 0 + (1 - 1/2) = 0.5 (kept from its last turn it would be 0.5 + 0.5 = 1);
    # w_a += 1 * 1 * z_a = 0.5 (else 1.0)
    close(a.trace, [[[0.5]]])
    close(a.weight, [[[0.5]]])
    close(b.weight, [[[0.0]]])  # b paused
    close(b.trace, [[[0.5]]])
    act(REST, REST)  # s4
    net.learn(F([1.0]), NO, None)  # count 3: b's turn begins: z_b cleared, then its s3 score
    # b's s3 action was 0 at p = 1/2: z_b = -0.5 (else 0.5 - 0.5 = 0); w_b = -0.5 (else 0)
    close(b.trace, [[[-0.5]]])
    close(b.weight, [[[-0.5]]])
    close(a.weight, [[[0.5]]])
    assert net.schedule.count == 4


def test_apca_keeps_a_groups_traces_from_step_to_step_within_its_turn():
    """APCA(2): a turn is two steps; traces are cleared when a turn begins, not at every
    step of it (within a turn the group learns as it would without APCA)."""
    net = apca_network(k=2)
    a, b = net.nodes["a"], net.nodes["b"]

    def act(draw_a, draw_b):
        net.act(X, noise={"a": F([[draw_a]]), "b": F([[draw_b]])})

    act(FIRE, FIRE)  # s0: a = 1, b = 1 (p = 1/2 for both)
    act(FIRE, FIRE)  # s1
    net.learn(F([0.0]), NO, None)  # count 0: a's turn; z_a = 0.5, w_a += 0
    close(a.trace, [[[0.5]]])
    act(REST, FIRE)  # s2
    net.learn(F([1.0]), NO, None)  # count 1: still a's turn: z_a = 0.5 + (1 - 1/2) = 1
    # w_a += 1 * 1 * 1 = 1 (cleared at this step too, z_a would be 0.5 and w_a 0.5)
    close(a.trace, [[[1.0]]])
    close(a.weight, [[[1.0]]])
    close(b.weight, [[[0.0]]])  # b waits for count 2
    close(b.trace, [[[0.0]]])
    act(REST, REST)  # s3
    net.learn(F([0.0]), NO, None)  # count 2: b's turn begins: z_b = its s2 score 0.5
    close(b.trace, [[[0.5]]])
    close(a.trace, [[[1.0]]])  # a paused: its trace waits
    assert net.schedule.count == 3


def test_one_network_step_is_every_nodes_own_rule_with_the_critics_error_and_the_gates(
    both_kernels,
):
    """``learn`` applies each node's rule to the transition, as the nodes do alone.

    The same network is stepped twice: by ``act``/``learn``, and node by node
    by hand (each node's ``act`` on its inputs, the critic's ``learn`` first,
    its TD error to the primitives, the selected primitive's gate). Both end
    in the same state, and every learning node's weights moved. On the eager
    path the two are the same torch code, so they must agree exactly; on the
    native path the network runs the fused C plan while the nodes alone run
    their eager rules, and the compiler may contract a multiply-add where torch
    rounds twice: a few float32 ulps (seen: 3e-8 on weights near 0.3), far
    below any slip in a rule (the smallest update here is about 1e-2).
    """
    tol = {"atol": 0, "rtol": 0} if both_kernels == "eager" else {"atol": 1e-6, "rtol": 1e-5}

    def build():
        nodes = {
            "features": Wire(QLambda(6, 2, alpha=0.3, init_std=0.5), ["obs"]),
            "critic": Wire(TDCritic(alpha=0.2, gamma=0.9, lam=0.5), ["features"]),
            "agent": Wire(QLambda(1, 2, alpha=0.2, epsilon=0.2), ["features"]),
            "primitives": Wire(primitives((2, 3)), ["features"], critic="critic"),
            "action": Wire(Multiplexer(), ["agent", "primitives"]),
        }
        return CoagentNetwork(nodes, "action", observation_space=OBS, batch_size=2, seed=4)

    net, by_hand = build(), build()
    g = torch.Generator().manual_seed(0)
    before = {k: v.clone() for k, v in net.state_dict().items() if k.endswith("weight")}
    nodes = by_hand.nodes
    selected_prev = None
    sampled = ("features", "agent", "primitives")
    for step in range(4):
        obs = torch.rand(2, 1, generator=g)
        noise = {n: torch.rand(nodes[n].noise_shape(), generator=g) for n in sampled}
        out = net.act(obs, noise=noise)
        f = nodes["features"].act(obs, noise=noise["features"])
        nodes["critic"].act(f)
        k = nodes["agent"].act(f, noise=noise["agent"])
        p = nodes["primitives"].act(f, noise=noise["primitives"])
        by_hand_out = nodes["action"].act(k, p)
        assert torch.equal(out, by_hand_out), f"step {step}: the network acted otherwise"
        assert torch.equal(out, p[torch.arange(2), k.view(-1)])
        if step:
            reward = torch.randn(2, generator=g)
            done = F([False, step == 2])
            net.learn(reward, done, None)
            delta = nodes["critic"].learn(reward, done, None)
            nodes["features"].learn(reward, done, None)
            nodes["agent"].learn(reward, done, None)
            gate = torch.nn.functional.one_hot(selected_prev, 2).bool()[:, :, None]
            nodes["primitives"].learn(
                reward, done, None, td_error=delta, active=gate.expand(2, 2, 3)
            )
            for name in ("features", "critic", "agent", "primitives"):
                torch.testing.assert_close(
                    net.nodes[name].weight,
                    nodes[name].weight,
                    **tol,
                    msg=lambda m, name=name, step=step: f"step {step}, {name}.weight: {m}",
                )
        selected_prev = k.view(-1)
    state, expected = net.state_dict(), by_hand.state_dict()
    for key, value in expected.items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(state[key], value, **tol, msg=key)
    for key in ("features", "critic", "agent", "primitives"):
        weight = f"nodes.{key}.weight"
        assert not torch.equal(state[weight], before[weight]), f"{key} did not learn"
