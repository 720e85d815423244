"""Benchmark: full learning steps per second of the paper-sized coagent network.

    python -m coagents.bench [--json] [--steps N] [--threads T] [--device cpu|cuda]

Builds the network of ``conf/network/paper_cn.yaml`` (1000 Q(lambda) binary
feature units over the 20 LIDAR inputs plus a bias, an agent over 10 motor
primitives using the 1000 features, 10 x 50 state-independent Bernoulli actor
units, one critic on the features, the multiplexer, APCA(0)) on the batched
LIDAR room, and times complete steps: act, environment step and every update,
for 1 trial and for 32 batched trials. For reference it also times the same
network built from single-unit modules stepped in a Python loop (1500 units),
and reports peak resident memory for 32 trials.

Timings are the best of several repeats (other work on the machine only
slows a repeat down).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from coagents.config import register_configs
from coagents.experiment import build_env, build_learner
from coagents.network import CoagentNetwork, Node
from coagents.nodes import BasisNode, Concat, Multiplexer
from coagents.units import BernoulliActor, QLambda, TDCritic

CONF = Path(__file__).resolve().parents[1] / "conf"


def paper_setup(trials: int, device: str):
    """The LIDAR env and the paper network for ``trials`` trials, as ``train.py`` builds them."""
    register_configs()
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[f"trainer.trials={trials}", f"device={device}"])
    env = build_env(cfg)
    return env, build_learner(cfg, env)


def time_steps(env, learner, steps: int, repeats: int = 5) -> float:
    """Best seconds per full learning step."""
    action = learner.act(env.reset(seed=0))

    def run(n: int) -> None:
        nonlocal action
        for _ in range(n):
            obs, reward, terminated, truncated = env.step(action)
            action = learner.act(obs)
            learner.learn(reward, terminated | truncated)

    run(max(steps // 10, 5))  # warm up
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run(steps)
        if env.device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, (time.perf_counter() - start) / steps)
    return best


class UnitLoop:
    """The paper network as 1500 single-unit modules stepped one by one (the reference)."""

    def __init__(self, n_features: int = 1000, n_primitives: int = 10) -> None:
        features = [f"f{i}" for i in range(n_features)]
        nodes = {"lidar": Node(BasisNode("identity"), ["obs"])}
        for name in features:
            unit = QLambda(
                1,
                2,
                alpha=0.01,
                lam=0.5,
                epsilon=0.01,
                init_std=1.0,
                tie_break="first",
                normalize_step=True,
            )
            nodes[name] = Node(unit, ["lidar"])
        nodes["critic"] = Node(TDCritic(alpha=0.1, normalize_step=True), features)
        nodes["agent"] = Node(QLambda(1, n_primitives, alpha=0.1, normalize_step=True), features)
        for p in range(n_primitives):
            units = [f"b{p}_{j}" for j in range(50)]
            for name in units:
                nodes[name] = Node(BernoulliActor(1, state_independent=True), [], critic="critic")
            nodes[f"p{p}"] = Node(Concat(), units)  # primitive p: its 50 units side by side
        sources = [f"p{p}" for p in range(n_primitives)]
        nodes["action"] = Node(Multiplexer(gate_credit=False), ["agent", *sources])
        self.network = CoagentNetwork(nodes, output="action")


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        prog="python -m coagents.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--steps", type=int, default=200, help="timed steps per repeat")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--loop-steps", type=int, default=3, help="steps for the unit loop")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)

    env1, net1 = paper_setup(1, args.device)
    per_step_1 = time_steps(env1, net1, args.steps)
    loop = UnitLoop().network.setup(
        env1.single_observation_space, env1.single_action_space, batch_size=1
    )
    per_step_loop = time_steps(env1, loop, args.loop_steps, repeats=1)
    del loop
    env32, net32 = paper_setup(32, args.device)
    per_step_32 = time_steps(env32, net32, max(args.steps // 4, 20))
    results = {
        "device": args.device,
        "threads": args.threads,
        "steps_per_s_1": round(1.0 / per_step_1, 1),
        "trial_steps_per_s_32": round(32.0 / per_step_32, 1),
        "unit_loop_steps_per_s": round(1.0 / per_step_loop, 2),
        "speedup_vs_unit_loop": round(per_step_loop / per_step_1, 1),
        "peak_rss_mib_32": round(peak_rss_mib(), 1),
        "torch": torch.__version__,
    }
    if args.json:
        print(json.dumps(results))
    else:
        print(
            f"paper network (1000 features, 10 x 50 primitives) on the batched LIDAR room, "
            f"{args.device}, {args.threads} thread(s):"
        )
        print(f"  1 trial                  {results['steps_per_s_1']:>10,.0f} steps/s")
        print(f"  32 batched trials        {results['trial_steps_per_s_32']:>10,.0f} trial-steps/s")
        print(
            f"  per-unit Python loop     {results['unit_loop_steps_per_s']:>10,.1f} steps/s "
            f"(vectorised: {results['speedup_vs_unit_loop']:,.0f}x faster)"
        )
        print(f"  peak memory (32 trials)  {results['peak_rss_mib_32']:>10,.0f} MiB")
    return results


if __name__ == "__main__":
    main()
