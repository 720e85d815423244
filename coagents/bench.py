"""Benchmark: full learning steps per second of the paper-sized coagent network.

    python -m coagents.bench [--json] [--steps N] [--repeats R] [--threads T] [--device cpu|cuda]
    python -m coagents.bench --breakdown [--trials B ...]

Builds the network of ``conf/network/paper_cn.yaml`` (1000 Q(lambda) binary
feature units over the 20 LIDAR inputs plus a bias, an agent over 10 motor
primitives using the 1000 features, 10 x 50 state-independent Bernoulli actor
units, one critic on the features, the multiplexer, APCA(0)) on the batched
LIDAR room, and times complete steps: act, environment step and every update,
for 1 trial and for 32 batched trials. For reference it also times the same
network built from single-unit modules stepped in a Python loop (1500 units),
and reports peak resident memory for 32 trials.

Timings are the best of many short repeats (``--repeats`` of ``--steps``
steps each): other work on a shared machine only ever slows a repeat down,
and short repeats let some of them run undisturbed. Which code runs is the
populations' ``kernel`` setting (``auto``: the native kernels of
:mod:`coagents.native` when available); ``COAGENTS_NATIVE=0`` times the eager
torch code instead. ``--threads`` defaults to torch's own default, one per
core: with 32 trials the threads split the trials; for one trial one
thread is as fast (``train.py`` defaults to ``threads=1`` so that a sweep can
run one job per core).

``--breakdown`` instead prints where a step's time goes, for each batch size
given by ``--trials``: the environment step, every node's ``act`` and
``learn``, the network's own bookkeeping (random draws, credit gates, the APCA
schedule), and three reference figures: the number of ATen operations a
step calls (from the profiler), one pass over the feature units'
weights (a copy of ``32 x 21 x 2000`` floats for 32 trials: the memory
bandwidth that bounds the batched step) and one trivial tensor operation (the
per-operation overhead that bounds a single trial).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from collections import Counter
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from coagents.config import register_configs
from coagents.experiment import build_env, build_learner
from coagents.network import CoagentNetwork, Wire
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


def time_steps(env, learner, steps: int, repeats: int = 30) -> float:
    """Best seconds per full learning step."""
    action = learner.act(env.reset(seed=0))
    action = run_steps(env, learner, action, max(steps // 10, 5))  # warm up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        action = run_steps(env, learner, action, steps)
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def run_steps(env, learner, action: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` full learning steps from ``action``; returns the next action."""
    for _ in range(n):
        obs, reward, terminated, truncated, _ = env.step(action)  # (no time limit here)
        action = learner.act(obs)
        learner.learn(reward, terminated, truncated)
    _synchronize(env.device)
    return action


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":  # kernels run asynchronously: wait before reading the clock
        torch.cuda.synchronize()


def _timed(obj, method: str, key: str, totals: Counter, device: torch.device) -> None:
    """Wrap ``obj.method`` so that its wall time accumulates in ``totals[key]``."""
    inner = getattr(obj, method)

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = inner(*args, **kwargs)
        _synchronize(device)
        totals[key] += time.perf_counter() - start
        return out

    setattr(obj, method, wrapper)


def breakdown(trials: int, device: str, steps: int) -> dict[str, float]:
    """Microseconds per learning step spent in each part, for ``trials`` batched trials."""
    env, net = paper_setup(trials, device)
    totals: Counter = Counter()
    _timed(env, "step", "env.step", totals, env.device)
    for name, node in net.graph.items():
        _timed(node.module, "act", f"{name}.act", totals, env.device)
        if node.module.learns:
            _timed(node.module, "learn", f"{name}.learn", totals, env.device)
    _timed(net, "act", "network.act", totals, env.device)
    _timed(net, "learn", "network.learn", totals, env.device)
    action = run_steps(env, net, net.act(env.reset(seed=0)), max(steps // 10, 5))  # warm up
    totals.clear()
    start = time.perf_counter()
    action = run_steps(env, net, action, steps)
    total = time.perf_counter() - start
    per_step = {key: 1e6 * value / steps for key, value in totals.items()}
    nodes = [k for k in per_step if not k.startswith(("network.", "env."))]
    per_step["network bookkeeping"] = (
        per_step.pop("network.act")
        + per_step.pop("network.learn")
        - sum(per_step[k] for k in nodes)
    )
    per_step["total"] = 1e6 * total / steps
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        run_steps(env, net, action, 10)
    calls = sum(e.count for e in prof.key_averages() if e.key.startswith("aten::"))
    per_step["ref: ATen calls per step (nested included)"] = calls / 10
    weight = net.graph["features"].module.weight
    copy = torch.empty_like(weight)
    per_step["ref: one pass over the feature weights"] = 1e6 * _best_seconds(
        lambda: copy.copy_(weight)
    )
    tiny = torch.zeros(8, device=weight.device)
    per_step["ref: one trivial tensor op"] = 1e6 * _best_seconds(lambda: tiny.add_(tiny))
    return per_step


def _best_seconds(fn, calls: int = 200, repeats: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def print_breakdown(tables: dict[int, dict[str, float]]) -> None:
    sizes = list(tables)
    keys = sorted(
        tables[sizes[0]], key=lambda k: (k.startswith("ref:"), k == "total", -tables[sizes[0]][k])
    )
    print("microseconds per learning step (paper network, batched LIDAR room):")
    print(f"  {'part':42s}" + "".join(f"{f'{b} trial(s)':>16s}" for b in sizes))
    for key in keys:
        print(f"  {key:42s}" + "".join(f"{tables[b][key]:>16,.1f}" for b in sizes))


class UnitLoop:
    """The paper network as 1500 single-unit modules stepped one by one (the reference)."""

    def __init__(self, n_features: int = 1000, n_primitives: int = 10) -> None:
        features = [f"f{i}" for i in range(n_features)]
        nodes = {"lidar": Wire(BasisNode("identity"), ["obs"])}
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
            nodes[name] = Wire(unit, ["lidar"])
        nodes["critic"] = Wire(TDCritic(alpha=0.1, normalize_step=True), features)
        nodes["agent"] = Wire(QLambda(1, n_primitives, alpha=0.1, normalize_step=True), features)
        for p in range(n_primitives):
            units = [f"b{p}_{j}" for j in range(50)]
            for name in units:
                nodes[name] = Wire(BernoulliActor(1, state_independent=True), [], critic="critic")
            nodes[f"p{p}"] = Wire(Concat(), units)  # primitive p: its 50 units side by side
        sources = [f"p{p}" for p in range(n_primitives)]
        nodes["action"] = Wire(Multiplexer(gate_credit=False), ["agent", *sources])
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
    parser.add_argument("--steps", type=int, default=20, help="timed steps per repeat")
    parser.add_argument("--repeats", type=int, default=40, help="repeats (the best counts)")
    parser.add_argument(
        "--threads",
        type=int,
        default=torch.get_num_threads(),
        help="torch intra-op threads (default: torch's default, one per core: %(default)s)",
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--loop-steps", type=int, default=3, help="steps for the unit loop")
    parser.add_argument(
        "--breakdown", action="store_true", help="print where a step's time goes instead"
    )
    parser.add_argument(
        "--trials", type=int, nargs="+", default=[1, 32], help="batch sizes for --breakdown"
    )
    args = parser.parse_args(argv)
    if any(b < 1 for b in args.trials):
        parser.error(f"--trials must be positive batch sizes, got {args.trials}")
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    if args.steps < 1 or args.repeats < 1:
        parser.error(f"--steps and --repeats must be >= 1, got {args.steps} and {args.repeats}")
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    if args.breakdown:
        steps = args.steps * args.repeats  # one window: the parts are timed together
        tables = {b: breakdown(b, args.device, steps) for b in args.trials}
        if args.json:
            print(json.dumps({str(b): t for b, t in tables.items()}))
        else:
            print_breakdown(tables)
        return tables

    env1, net1 = paper_setup(1, args.device)
    per_step_1 = time_steps(env1, net1, args.steps, args.repeats)
    loop = UnitLoop().network.setup(
        env1.single_observation_space, env1.single_action_space, batch_size=1
    )
    per_step_loop = time_steps(env1, loop, args.loop_steps, repeats=1)
    del loop
    env32, net32 = paper_setup(32, args.device)
    per_step_32 = time_steps(env32, net32, args.steps, args.repeats)
    results = {
        "device": args.device,
        "threads": args.threads,
        "steps_per_s_1": round(1.0 / per_step_1, 1),
        "trial_steps_per_s_32": round(32.0 / per_step_32, 1),
        "unit_loop_steps_per_s": round(1.0 / per_step_loop, 2),
        "speedup_vs_unit_loop": round(per_step_loop / per_step_1, 1),
        "peak_rss_mib_32": round(peak_rss_mib(), 1),
        "kernels": "native" if net1.graph["features"].module._native is not None else "eager",
        "torch": torch.__version__,
    }
    if args.json:
        print(json.dumps(results))
    else:
        print(
            f"paper network (1000 features, 10 x 50 primitives) on the batched LIDAR room, "
            f"{args.device}, {args.threads} thread(s), {results['kernels']} kernels:"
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
