"""A coagent network in plain Python (no Hydra) on Gymnasium's CartPole-v1.

    python examples/cartpole_coagents.py --episodes 100 --trials 4

The network: a Fourier basis of the observation, 32 Q(lambda) coagents that
learn binary features of it, and a Sarsa(lambda) agent over both. The loop
below is the whole learner protocol (coagents/learner.py): act on the first
observation, then env step, act on the next observation (and, where a time
limit cut an episode, on its final observation), learn.
"""

from __future__ import annotations

import argparse

import torch

from coagents.hyper import LogUniform, Uniform
from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Concat
from coagents.units import QLambda
from coagents.vector_env import make_vector_env


def build_network() -> CoagentNetwork:
    bounds = dict(low=[-2.4, -3.0, -0.21, -3.5], high=[2.4, 3.0, 0.21, 3.5])
    return CoagentNetwork(
        {
            "basis": Wire(BasisNode("fourier", order=3, coupled=True, **bounds), ["obs"]),
            "features": Wire(
                QLambda(
                    32,
                    2,
                    alpha=LogUniform(1e-3, 0.1),
                    lam=Uniform(0.0, 0.9),
                    epsilon=LogUniform(1e-3, 0.05),
                    init_std=1.0,
                    normalize_step=True,
                ),
                ["basis"],
            ),
            "state": Wire(Concat(), ["basis", "features"]),
            "agent": Wire(
                QLambda(
                    1,
                    2,
                    algorithm="sarsa",
                    alpha=0.03,
                    lam=0.8,
                    epsilon=0.01,
                    normalize_step=True,
                    init_value=20.0,
                ),
                ["state"],
            ),
        },
        output="agent",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per trial")
    parser.add_argument("--trials", type=int, default=4, help="independent trials, batched")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(1)
    env = make_vector_env("CartPole-v1", args.trials)
    net = build_network().setup(
        env.single_observation_space,
        env.single_action_space,
        batch_size=args.trials,
        seed=args.seed,
    )

    lengths = [[] for _ in range(args.trials)]
    steps = torch.zeros(args.trials, dtype=torch.long)
    action = net.act(env.reset(seed=args.seed))
    while min(len(done) for done in lengths) < args.episodes:
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated | truncated
        # for finished trials, obs already starts the next episode; where an episode was cut
        # by the time limit, the network bootstraps from its final observation
        final_obs = info["final_obs"] if bool(truncated.any()) else None
        action = net.act(obs, final_obs=final_obs)
        net.learn(reward, terminated, truncated)
        steps += 1
        for trial in done.nonzero().flatten().tolist():
            lengths[trial].append(int(steps[trial]))
            steps[trial] = 0

    for start in range(0, args.episodes, max(args.episodes // 10, 1)):
        block = [n for trial in lengths for n in trial[start : start + max(args.episodes // 10, 1)]]
        print(f"episodes {start + 1:4d}+: mean length {sum(block) / len(block):6.1f}")


if __name__ == "__main__":
    main()
