"""A digest of fused runs, for comparing builds of the kernels (tests/test_native.py).

``python -m tests.native_digest`` drives two networks on the fused kernels
and prints one line: the kernels each node ran, then a SHA-256 of every
action, TD-error signal and state tensor the runs produced. Run under
different ``COAGENTS_NATIVE_MARCH`` settings it shows whether the kernels'
vector paths (AVX-512, AVX2) compute exactly what their plain loops compute.

- The paper network on the LIDAR room (9 trials, 30 steps, ``act_learn``):
  the features' binary selection over 1000 units, the agent's sparse
  products over 10 actions, the primitives' sigmoids, the room's C step.
- A small network on random observations (60 steps, truncations on every
  fourth step): 30 binary features (a tail after the vectors' width), an
  agent over 3 actions (a partial vector), state-independent primitives.
"""

from __future__ import annotations

import hashlib

import torch
from gymnasium import spaces

from coagents.bench import paper_setup
from coagents.network import CoagentNetwork
from coagents.nodes import Multiplexer
from coagents.units import BernoulliActor, QLambda, TDCritic

B = 5


def _small_network() -> CoagentNetwork:
    nodes = {
        "features": dict(module=QLambda(30, 2, alpha=0.01, init_std=1.0), inputs=["obs"]),
        "critic": dict(module=TDCritic(normalize_step=True), inputs=["features"]),
        "agent": dict(module=QLambda(1, 3, alpha=0.2, normalize_step=True), inputs=["features"]),
        "primitives": dict(module=BernoulliActor((3, 4), state_independent=True), critic="critic"),
        "action": dict(module=Multiplexer(), inputs=["agent", "primitives"]),
    }
    return CoagentNetwork(
        nodes, output="action", observation_space=spaces.Box(-1.0, 1.0, (6,)), batch_size=B, seed=3
    )


def digest() -> str:
    h = hashlib.sha256()

    def add(value) -> None:
        if isinstance(value, dict):
            for key in sorted(value):
                h.update(key.encode())
                add(value[key])
        elif isinstance(value, torch.Tensor):
            h.update(value.detach().contiguous().cpu().numpy().tobytes())

    torch.set_num_threads(2)
    env, net = paper_setup(9, "cpu")
    kernels = set(net.kernels().values())
    action = net.act(env.reset(seed=0))
    for _ in range(30):
        obs, reward, terminated, truncated, _ = env.step(action)
        action, signals = net.act_learn(obs, reward, terminated, truncated)
        add(action), add(signals)
    add(net.state_dict())

    net = _small_network()
    kernels |= set(net.kernels().values())
    g = torch.Generator().manual_seed(0)
    for step in range(60):
        final = truncated = None
        if step and step % 4 == 0:
            final = torch.rand(B, 6, generator=g) * 2 - 1
            truncated = torch.rand(B, generator=g) < 0.6
        add(net.act(torch.rand(B, 6, generator=g) * 2 - 1, final_obs=final))
        if step:
            reward, done = torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.1
            add(net.learn(reward, done, truncated))
    add(net.state_dict())
    return f"{','.join(sorted(kernels))} {h.hexdigest()}"


if __name__ == "__main__":
    print(digest())
