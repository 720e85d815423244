"""Cost per step of K&S, NAC and the coagent network on the batched LIDAR room.

    python -m coagents.baselines.bench                  # 20 trials, a table
    python -m coagents.baselines.bench --trials 4 --steps 200 --json

For each learner (built from conf/baseline/ks.yaml, conf/baseline/nac.yaml and
conf/network/paper_cn.yaml through Hydra's compose API, so the benchmark runs
what ``train.py`` runs) it reports

- speed: batch steps per second of the trainer's inner loop (``env.step``,
  ``act``, ``learn``), trial-steps per second (times the number of trials)
  and the learner's share of the time;
- arithmetic per trial-step, counted by intercepting every tensor operation
  (a ``TorchDispatchMode``) over ``--count-steps`` steps (for NAC a whole
  number of its blocked updates of ``A``): multiply-adds of
  matrix products (``mm``, ``bmm``, ``addmm``, ``baddbmm``, ``mv``, ...) and
  element-wise operations (one per output element, or per input element for
  reductions; copies, views, allocation and random-number generation are not
  counted); each learner's counts are for ``act`` + ``learn`` only;
- for NAC, the arithmetic of one policy update (flushing the buffered rank-one
  terms, the 1071 x 1071 regularised solve: ``A^T A``, ``A^T b``, Cholesky and
  two triangular solves) per trial, and that cost spread over the
  ``update_every`` steps between updates.

The paper: NAC needs ~10x the multiplications and additions per step of the
whole coagent network, plus inverting a 1071 x 1071 matrix per policy update.
The ``ratios`` rows give ours.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

CONF = Path(__file__).resolve().parents[2] / "conf"
LEARNERS = ("cn", "ks", "nac")

_aten = torch.ops.aten
#: operations that move, view, allocate or draw: not arithmetic
_FREE = {
    "view", "_unsafe_view", "reshape", "expand", "t", "transpose", "permute", "select", "slice",
    "unsqueeze", "squeeze", "as_strided", "detach", "alias", "lift_fresh", "clone", "copy_",
    "copy", "_to_copy", "to", "empty", "empty_like", "empty_strided", "new_empty",
    "new_empty_strided", "zeros", "zeros_like", "new_zeros", "ones", "ones_like", "new_ones",
    "full", "full_like", "new_full", "fill_", "fill", "zero_", "arange", "rand", "rand_like",
    "randint", "random_", "uniform_", "normal_", "bernoulli_", "bernoulli", "index_select",
    "index", "index_put_", "index_put", "_index_put_impl_", "masked_select", "nonzero", "cat",
    "stack", "split", "split_with_sizes", "unbind", "diagonal", "_local_scalar_dense", "item",
    "set_", "resize_", "lift_fresh_copy", "scalar_tensor", "_reshape_alias", "unfold",
    "flatten", "contiguous", "zero", "random", "uniform", "normal", "one_hot", "eye",
    "narrow", "repeat", "gather", "scatter",
    "scatter_", "masked_fill_", "masked_fill", "where", "_to_dense", "is_nonzero", "equal",
    "slice_scatter", "select_scatter", "_has_compatible_shallow_copy_type", "sort", "topk",
}  # fmt: skip


def _shape(x) -> tuple[int, ...]:
    return tuple(x.shape) if isinstance(x, torch.Tensor) else ()


def matmul_macs(name: str, args) -> int | None:
    """Multiply-adds of a matrix product, or ``None`` if ``name`` is not one."""
    if name in ("mm", "addmm", "bmm", "baddbmm", "addbmm"):
        a, b = (args[1], args[2]) if name.startswith("add") or name == "baddbmm" else args[:2]
        sa, sb = _shape(a), _shape(b)
        batch = sa[0] if len(sa) == 3 else 1
        return batch * sa[-2] * sa[-1] * sb[-1]
    if name in ("mv", "addmv"):
        a = args[1] if name == "addmv" else args[0]
        sa = _shape(a)
        return sa[0] * sa[1]
    if name in ("dot", "vdot"):
        return _shape(args[0])[0]
    if name == "linalg_cholesky_ex":
        n = _shape(args[0])[-1]
        return math.prod(_shape(args[0])[:-2]) * n**3 // 6
    if name in ("cholesky_solve", "_cholesky_solve_helper", "linalg_solve_triangular"):
        sb, sl = _shape(args[0]), _shape(args[1])
        n, k = sl[-1], sb[-1]
        return math.prod(sb[:-2]) * n * n * k
    return None


class OpCounter(TorchDispatchMode):
    """Counts multiply-adds of matrix products and element-wise operations."""

    def __init__(self) -> None:
        super().__init__()
        self.matmul = 0
        self.elementwise = 0
        self.by_op: dict[str, int] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        name = func.overloadpacket.__name__
        if name.endswith("_") and not name.endswith("__"):
            name = name[:-1]  # in-place variants count as their functional form
        macs = matmul_macs(name, args)
        if macs is not None:
            self.matmul += macs
            self.by_op[name] = self.by_op.get(name, 0) + macs
        elif name not in _FREE:
            sizes = [x.numel() for x in (*args, *kwargs.values()) if isinstance(x, torch.Tensor)]
            outs = out if isinstance(out, (tuple, list)) else (out,)
            sizes += [x.numel() for x in outs if isinstance(x, torch.Tensor)]
            n = max(sizes, default=0)
            self.elementwise += n
            self.by_op[name] = self.by_op.get(name, 0) + n
        return out

    @property
    def total(self) -> int:
        return self.matmul + self.elementwise


# the network's populations, which run the native kernels unless told otherwise
CN_POPULATIONS = ("features", "critic", "agent", "primitives")


def compose_learner(
    which: str, trials: int, seed: int = 0, device: str = "cpu", eager: bool = False
):
    """The learner ``train.py`` builds for ``baseline=ks``, ``baseline=nac`` or no baseline.

    ``eager=True`` makes the network's populations run their torch code (the
    native kernels' arithmetic is invisible to the operation counter).
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    from coagents.config import register_configs

    register_configs()
    overrides = [f"trainer.trials={trials}", f"seed={seed}", f"device={device}"]
    if which != "cn":
        overrides.append(f"baseline={which}")
    elif eager:
        overrides += [f"+network.nodes.{name}.module.kernel=eager" for name in CN_POPULATIONS]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    key = "network" if which == "cn" else "baseline"
    return instantiate(cfg[key], _convert_="all"), cfg


def bench_one(which: str, trials: int, steps: int, warmup: int, count_steps: int, device: str):
    from coagents.vector_env import make_vector_env

    learner, cfg = compose_learner(which, trials, device=device)
    env = make_vector_env(
        cfg.env.id, trials, device=device, kwargs=dict(cfg.env.kwargs), max_episode_steps=None
    )
    learner = learner.setup(
        env.single_observation_space, env.single_action_space, batch_size=trials, device=device
    )
    obs = env.reset(seed=0)
    action = learner.act(obs)

    def step(action):
        obs, reward, terminated, truncated, _ = env.step(action)  # (no time limit here)
        t0 = time.perf_counter()
        action = learner.act(obs)
        learner.learn(reward, terminated, truncated)
        return action, time.perf_counter() - t0

    for _ in range(warmup):
        action, _ = step(action)
    start, learner_time = time.perf_counter(), 0.0
    for _ in range(steps):
        action, dt = step(action)
        learner_time += dt
    wall = time.perf_counter() - start
    result = {
        "learner": which,
        "trials": trials,
        "steps": steps,
        "batch_steps_per_s": steps / wall,
        "trial_steps_per_s": trials * steps / wall,
        "learner_share": learner_time / wall,
        "learner_ms_per_batch_step": 1e3 * learner_time / steps,
    }
    # arithmetic of act + learn, per trial-step, over count_steps steps; for NAC a whole
    # number of its block updates of A (starting right after one), so they are amortised
    if hasattr(learner, "flush"):
        learner.flush()
        block = learner.flush_every
        count_steps = block * math.ceil(count_steps / block)
    if which == "cn":  # count the same rules, run by the eager code
        learner = compose_learner(which, trials, device=device, eager=True)[0].setup(
            env.single_observation_space, env.single_action_space, batch_size=trials, device=device
        )
        action = learner.act(obs)
    counter = OpCounter()
    for _ in range(count_steps):
        obs, reward, terminated, truncated, _ = env.step(action)
        with counter:
            action = learner.act(obs)
            learner.learn(reward, terminated, truncated)
    per = trials * count_steps
    result["macs_per_step"] = counter.total / per
    result["matmul_macs_per_step"] = counter.matmul / per
    result["elementwise_per_step"] = counter.elementwise / per
    result["counted_steps"] = count_steps
    result["top_ops"] = dict(sorted(counter.by_op.items(), key=lambda kv: -kv[1])[:6])
    if which == "nac":
        update = OpCounter()
        rows = torch.ones(trials, dtype=torch.bool, device=learner.device)
        t0 = time.perf_counter()
        with update:
            learner._improve(rows, learner._solve(rows))
        seconds = time.perf_counter() - t0
        result["system_size"] = learner.n_stats
        result["update_macs"] = update.total / trials
        result["update_seconds"] = seconds
        result["update_seconds_per_trial"] = seconds / trials
        result["update_every"] = learner.update_every
        result["macs_per_step_with_updates"] = (
            result["macs_per_step"] + result["update_macs"] / learner.update_every
        )
    env.close()
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20, help="trials batched (the paper's 20)")
    parser.add_argument("--steps", type=int, default=300, help="timed batch steps per learner")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--count-steps", type=int, default=64, help="steps the op counter sees")
    parser.add_argument("--learners", default="cn,ks,nac", help="comma-separated: cn,ks,nac")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    which = [w.strip() for w in args.learners.split(",") if w.strip()]
    unknown = set(which) - set(LEARNERS)
    if unknown:
        parser.error(f"unknown learners {sorted(unknown)}; choose from {LEARNERS}")
    results = {
        w: bench_one(w, args.trials, args.steps, args.warmup, args.count_steps, args.device)
        for w in which
    }
    ratios = {}
    if "cn" in results:
        cn = results["cn"]
        for w in ("ks", "nac"):
            if w in results:
                ratios[f"{w}/cn macs_per_step"] = results[w]["macs_per_step"] / cn["macs_per_step"]
                ratios[f"{w}/cn learner_time"] = (
                    results[w]["learner_ms_per_batch_step"] / cn["learner_ms_per_batch_step"]
                )
        if "nac" in results:
            ratios["nac/cn macs_per_step_with_updates"] = (
                results["nac"]["macs_per_step_with_updates"] / cn["macs_per_step"]
            )
    report = {
        "device": args.device,
        "threads": args.threads,
        "torch": torch.__version__,
        "results": results,
        "ratios": ratios,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)
    return report


def print_table(report: dict) -> None:
    res = report["results"]
    print(
        f"LIDAR room, {next(iter(res.values()))['trials']} trials batched, "
        f"device {report['device']}, {report['threads']} thread(s)"
    )
    header = (
        f"{'learner':8} {'batch st/s':>11} {'trial st/s':>11} {'learner ms':>11} "
        f"{'share':>6} {'MACs/step':>11} {'matmul':>11} {'elementw.':>11}"
    )
    print(header)
    print("-" * len(header))
    for r in res.values():
        print(
            f"{r['learner']:8} {r['batch_steps_per_s']:11.1f} {r['trial_steps_per_s']:11.0f} "
            f"{r['learner_ms_per_batch_step']:11.3f} {r['learner_share']:6.0%} "
            f"{r['macs_per_step']:11.3g} {r['matmul_macs_per_step']:11.3g} "
            f"{r['elementwise_per_step']:11.3g}"
        )
    if "nac" in res:
        n = res["nac"]
        print(
            f"NAC policy update: a {n['system_size']} x {n['system_size']} system per trial, "
            f"{n['update_macs']:.3g} MACs and {n['update_seconds_per_trial']:.3f} s per trial; "
            f"every {n['update_every']} steps: {n['update_macs'] / n['update_every']:.3g} "
            "MACs per step"
        )
    for key, value in report["ratios"].items():
        print(f"ratio {key}: {value:.2f}")


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
