"""Benchmark: learning steps per second of the paper-sized coagent network, and what bounds them.

    python -m coagents.bench [--json] [--threads T] [--trials 1 32 128 512] [--skip PARTS]
    python -m coagents.bench --trials 1 --skip loop,train,busy --processes 20
    python -m coagents.bench --breakdown [--trials B ...]
    python -m coagents.bench --trainer-breakdown [--trials B ...] [--train-steps N]
    python -m coagents.bench --experiment          # also the whole paper_fig2 run (~75 s)

Builds the network of ``conf/network/paper_cn.yaml`` (1000 Q(lambda) binary
feature units over the 20 LIDAR inputs plus a bias, an agent over 10 motor
primitives using the 1000 features, 10 x 50 state-independent Bernoulli actor
units, one critic on the features, the multiplexer, APCA(0)) on the batched
LIDAR room, as ``train.py`` builds them, and times complete steps: the
environment step, ``act`` and ``learn``. Parts of the report, each measured
in its own process (a fresh heap, so that the peak resident memory is that
size's own):

- **sizes** (``--trials``, default 1, 32, 128, 512): per size the best time
  of ``--repeats`` short repeats of ``--steps`` steps (other work on a shared
  machine only ever slows a repeat down), the sustained rate over all
  repeats, the peak resident memory, and the **memory-traffic bound**: the
  time of one pass over the weights and traces of every population (each
  float read and written once, the trials split between the same threads,
  :func:`coagents.native.fused.stream_seconds`) divided by the time per step:
  the fraction of the step a learning step cannot do without; with
  ``--processes N``, each size in N fresh processes, the median one
  reported and every process's rate listed (fresh processes on a shared
  machine can differ for their whole life);
- **loop**: the same network built from 1500 single-unit modules stepped one
  by one (the reference the batched populations are measured against);
- **train** (30 trials, the paper's): ``train.py +experiment=paper_fig2`` as
  the README's commands give it (``threads=2``), cut at ``--train-steps``
  steps per trial, against the same network stepped alone for as many steps
  in the same way: the trainer's own overhead per step (bookkeeping, metrics,
  TensorBoard);
- **busy** (the thread trap, issue 14): two other multi-threaded torch
  processes are started and kept busy, and whole short runs are timed
  (sustained, not best of repeats) for 1 and 32 trials (each setting in
  turn, ``--rounds`` times, medians) and for ``train.py`` (three runs each):
  at the defaults (torch's default threads; ``threads=2`` for ``train.py``,
  as the README's commands give it) and with explicit ``threads=1`` and
  ``threads=2``. The defaults should stay within 1.5x of the best explicit
  setting under the same load.

The report names the machine: the CPU's model, the number of CPUs and the
vector paths the kernels were built with (``--json`` keys ``cpu``, ``cpus``,
``vector_paths``: ``avx512``, ``avx2`` or ``plain``). Figures from different
machines differ by far more than their run-to-run noise.

``--skip`` leaves parts out (``--skip busy,train,loop``). ``--experiment``
adds the whole ``train.py +experiment=paper_fig2 threads=2`` run (its wall
time). Which code runs is the populations' ``kernel`` setting (``auto``: the
fused kernels of :mod:`coagents.native`); ``COAGENTS_NATIVE=0`` times the
eager torch code instead. ``--threads`` defaults to torch's own default (one
per core).

``--breakdown`` instead prints where a step's time goes, for each batch size
given by ``--trials``: the environment step, the network's ``act_learn`` (the
C plan and the Python around it), every fused op alone (all trials, its
threads), and reference figures: the ATen operations a step calls
(profiler), one pass over the weights and traces, one trivial tensor
operation. Steps are made as the trainer makes them: ``act_learn``, the
network's ``act`` then ``learn`` in one call, with the table of the signals'
mean ``|delta|`` the trainer logs in place of copies of the signals
(``signal_means=True, copy_signals=False``).

``--trainer-breakdown`` prints where a step of ``train.py``'s loop goes
(``+experiment=paper_fig2``, default 1 and 30 trials, ``--train-steps`` steps
per trial, in this process): the environment step, ``act_learn``, the episode
statistics, the episode ends and the trainer's own rest
(:func:`trainer_breakdown`).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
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

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
PARTS = ("sizes", "loop", "train", "busy")
#: the competitors of the busy-machine figure: a training job's many mid-sized
#: parallel tensor operations on torch's default threads
COMPETITOR = (
    "import torch\n"
    "x, w = torch.randn(2048, 256), torch.randn(256, 256) / 16\n"
    "while True:\n"
    "    x = torch.tanh(x @ w)\n"
)


def paper_setup(trials: int, device: str):
    """The LIDAR env and the paper network for ``trials`` trials, as ``train.py`` builds them."""
    register_configs()
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[f"trainer.trials={trials}", f"device={device}"])
    env = build_env(cfg)
    return env, build_learner(cfg, env)


def run_steps(env, learner, action: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` full learning steps from ``action``, as the trainer makes them; returns the next
    action (``act_learn`` where the learner has it: ``act`` then ``learn`` in one call)."""
    both = getattr(learner, "act_learn", None)
    for _ in range(n):
        obs, reward, terminated, truncated, _ = env.step(action)  # (no time limit here)
        if both is not None:  # (with the table of mean |delta| the trainer asks for)
            action, *_ = both(
                obs, reward, terminated, truncated, signal_means=True, copy_signals=False
            )
        else:
            action = learner.act(obs)
            learner.learn(reward, terminated, truncated)
    _synchronize(env.device)
    return action


def time_steps(env, learner, steps: int, repeats: int = 30, budget: float = float("inf")):
    """``(best, sustained)`` seconds per step: the best repeat of ``steps`` steps,
    and all repeats together (``repeats`` of them, fewer if ``budget`` seconds run out)."""
    action = learner.act(env.reset(seed=0))
    action = run_steps(env, learner, action, max(steps // 10, 5))  # warm up
    best, total, done = float("inf"), 0.0, 0
    for _ in range(repeats):
        start = time.perf_counter()
        action = run_steps(env, learner, action, steps)
        elapsed = time.perf_counter() - start
        best, total, done = min(best, elapsed / steps), total + elapsed, done + steps
        if total > budget and done >= 3 * steps:
            break
    return best, total / done


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":  # kernels run asynchronously: wait before reading the clock
        torch.cuda.synchronize()


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _bound_seconds(net) -> float | None:
    """One pass over the weights and traces (``None`` when the network is not fused)."""
    if set(net.kernels().values()) == {"eager"}:
        return None
    from coagents.native.fused import stream_seconds

    return stream_seconds(net)


def measure_size(trials: int, device: str, steps: int, repeats: int, budget: float) -> dict:
    """The figures of one batch size (in this process)."""
    env, net = paper_setup(trials, device)
    best, sustained = time_steps(env, net, steps, repeats, budget)
    bound = _bound_seconds(net) if device == "cpu" else None
    return {
        "trials": trials,
        "trial_steps_per_s": round(trials / best, 1),
        "sustained_trial_steps_per_s": round(trials / sustained, 1),
        "us_per_step": round(1e6 * best, 1),
        "bound_us": None if bound is None else round(1e6 * bound, 1),
        "bound_fraction": None if bound is None else round(bound / best, 3),
        "peak_rss_mib": round(peak_rss_mib(), 1),
        "kernels": "native" if "native" in net.kernels().values() else "eager",
        "threads": torch.get_num_threads(),
    }


def sustained_rate(trials: int, device: str, steps: int) -> float:
    """Trial-steps per second of one whole run of ``steps`` steps (after a short warm-up)."""
    env, net = paper_setup(trials, device)
    action = run_steps(env, net, net.act(env.reset(seed=0)), 20)
    start = time.perf_counter()
    run_steps(env, net, action, steps)
    return trials * steps / (time.perf_counter() - start)


def _child(args: list[str], threads: int | None, env: dict | None = None) -> dict:
    """``python -m coagents.bench --child ...`` in a fresh process; its JSON line."""
    command = [sys.executable, "-m", "coagents.bench", *args]
    if threads is not None:
        command += ["--threads", str(threads)]
    result = subprocess.run(
        command, capture_output=True, text=True, cwd=ROOT, env=env, timeout=1800
    )
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def _median_process(args: list[str], threads: int | None, processes: int) -> dict:
    """One size measured in ``processes`` fresh processes: the run with the median rate
    (the lower of the two middle ones for an even count), with every run's rate in
    ``process_rates``. Fresh processes differ: on a shared virtual machine a process
    may run a whole measurement slower than the next (README "Benchmarks")."""
    runs = [_child(args, threads) for _ in range(processes)]
    median = sorted(runs, key=lambda run: run["trial_steps_per_s"])[(processes - 1) // 2]
    return {**median, "process_rates": [run["trial_steps_per_s"] for run in runs]}


def train_rate(threads: int | None, steps: int, extra: list[str] = ()) -> dict:
    """``train.py +experiment=paper_fig2`` cut at ``steps`` steps per trial: its summary figures."""
    with tempfile.TemporaryDirectory(prefix="coagents-bench-") as tmp:
        command = [
            sys.executable, str(ROOT / "train.py"), "+experiment=paper_fig2",
            f"trainer.trial_step_cap={steps}", "logger.progress=false", f"hydra.run.dir={tmp}/run",
            *extra,
        ]  # fmt: skip
        if threads is not None:
            command.append(f"threads={threads}")
        result = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=3600)
        if result.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{result.stderr[-3000:]}")
        summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
    return {
        "trial_steps_per_s": summary["trial_steps_per_second"],
        "wall_seconds": summary["wall_seconds"],
        "global_step": summary["global_step"],
    }


# -- where the time goes ----------------------------------------------------------------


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


def _op_seconds(plan, segment, index: int, repeats: int = 50) -> float:
    """The best time of one op of a plan segment alone (all trials, the plan's threads)."""
    saved = [op.enabled for op in segment.ops]
    for j, op in enumerate(segment.ops):
        op.enabled = int(j == index)
    try:
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            plan._run(segment, plan.learn_work)
            best = min(best, time.perf_counter() - start)
    finally:
        for op, enabled in zip(segment.ops, saved, strict=True):
            op.enabled = enabled
    return best


def breakdown(trials: int, device: str, steps: int) -> dict[str, float]:
    """Microseconds per learning step spent in each part, for ``trials`` batched trials."""
    env, net = paper_setup(trials, device)
    totals: Counter = Counter()
    _timed(env, "step", "env.step", totals, env.device)
    _timed(net, "act_learn", "network", totals, env.device)
    plan = net._fused()
    if plan is not None:
        _timed(plan, "_run", "plan", totals, env.device)
    action = run_steps(env, net, net.act(env.reset(seed=0)), max(steps // 10, 5))  # warm up
    totals.clear()
    start = time.perf_counter()
    action = run_steps(env, net, action, steps)
    total = time.perf_counter() - start
    parts = {key: 1e6 * value / steps for key, value in totals.items()}
    out = {"environment step": parts["env.step"]}
    if plan is not None:
        c_time = parts["plan"]
        out["network act + learn: the C plan"] = c_time
        out["network act + learn: Python around it"] = parts["network"] - c_time
        for kind, steps_list in (("act", plan.act_steps), ("learn", plan.learn_steps)):
            for segment in steps_list:
                if isinstance(segment, str):
                    continue
                for index, name in enumerate(segment.names):
                    seconds = _op_seconds(plan, segment, index)
                    key = f"op {kind}: {name}"
                    out[key] = out.get(key, 0.0) + 1e6 * seconds
    else:
        out["network act + learn (eager)"] = parts["network"]
    out["loop (the rest)"] = 1e6 * total / steps - parts["env.step"] - parts["network"]
    out["total"] = 1e6 * total / steps
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        run_steps(env, net, action, 10)
    calls = sum(e.count for e in prof.key_averages() if e.key.startswith("aten::"))
    out["ref: ATen calls per step (nested included)"] = calls / 10
    bound = _bound_seconds(net) if device == "cpu" else None
    if bound is not None:
        out["ref: one pass over the weights and traces"] = 1e6 * bound
    if plan is not None:  # (before each fused call: every tensor C uses still in place)
        out["ref: the plan's validity check"] = 1e6 * _best_seconds(plan.valid)
    tiny = torch.zeros(8, device=env.device)
    out["ref: one trivial tensor op"] = 1e6 * _best_seconds(lambda: tiny.add_(tiny))
    return out


#: the parts of train.py's step that trainer_breakdown times: (label, class, method)
TRAINER_PARTS = (
    ("environment step", "Trainer", "_env_step"),
    ("act_learn (the network)", "Trainer", "_act_learn"),
    ("episode statistics: reward, task metrics", "EpisodeStats", "add"),
    ("episode statistics: learning signals", "EpisodeStats", "add_signals"),
    ("episode ends: rows, logging, restarts", "Trainer", "_end_episodes"),
)


def trainer_breakdown(trials: int, steps: int) -> dict[str, float]:
    """Microseconds per step of ``train.py +experiment=paper_fig2`` with ``trials`` trials,
    by part: the experiment as train.py builds and runs it (TensorBoard, metrics,
    checkpoint), in this process, for ``steps`` steps per trial
    (``trainer.trial_step_cap``), with a timer around each part of
    :data:`TRAINER_PARTS` and around the whole step; the timers cost about a
    microsecond each. "The rest of the step" is the trainer's own bookkeeping
    between the parts (episode ends, step caps, the divergence guard)."""
    from coagents import episodes, trainer
    from coagents.experiment import prepare

    register_configs()
    overrides = [
        "+experiment=paper_fig2", f"trainer.trials={trials}", f"trainer.trial_step_cap={steps}",
        "logger.progress=false", f"threads={torch.get_num_threads()}",
    ]  # fmt: skip
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    owners = {"Trainer": trainer.Trainer, "EpisodeStats": episodes.EpisodeStats}
    timed = [(label, owners[owner], method) for label, owner, method in TRAINER_PARTS]
    timed.append(("step", trainer.Trainer, "_step"))
    seconds: Counter = Counter()
    calls: Counter = Counter()
    saved = [(cls, method, cls.__dict__[method]) for _, cls, method in timed]

    def timer(label, original):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                seconds[label] += time.perf_counter() - start
                calls[label] += 1

        return wrapper

    try:
        for label, cls, method in timed:
            setattr(cls, method, timer(label, getattr(cls, method)))
        with tempfile.TemporaryDirectory(prefix="coagents-bench-") as tmp:
            summary = prepare(cfg, Path(tmp) / "run").run()
    finally:
        for cls, method, original in saved:
            setattr(cls, method, original)
    n = summary["global_step"]
    out = {label: 1e6 * seconds[label] / n for label, _, _ in TRAINER_PARTS}
    out["the rest of the step"] = 1e6 * seconds["step"] / n - sum(out.values())
    out["step total"] = 1e6 * seconds["step"] / n
    out["ref: trial-steps/s of the run (its summary)"] = summary["trial_steps_per_second"]
    # (late in a run, when episodes are short, most steps end some trial's episode: there
    # the cost per call matters, which the first steps of a run, measured here, show too)
    ends = "episode ends: rows, logging, restarts"
    out["ref: one step's episode ends, us per call"] = 1e6 * seconds[ends] / max(calls[ends], 1)
    out["ref: steps with episode ends"] = calls[ends]
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def vector_paths() -> str | None:
    """The vector paths the kernels were built with (``avx512``, ``avx2``, ``plain``), or
    ``None`` where there are no kernels."""
    from coagents import native

    handle = native.kernels()
    return None if handle is None else handle.vector_paths().decode()


def _best_seconds(fn, calls: int = 200, repeats: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def print_breakdown(
    tables: dict[int, dict[str, float]], what: str = "paper network, batched LIDAR room"
) -> None:
    sizes = list(tables)
    keys = list(dict.fromkeys(k for table in tables.values() for k in table))
    print(f"microseconds per learning step ({what}):")
    print(f"  {'part':46s}" + "".join(f"{f'{b} trial(s)':>16s}" for b in sizes))
    for key in keys:
        cells = "".join(
            f"{tables[b][key]:>16,.1f}" if key in tables[b] else f"{'-':>16s}" for b in sizes
        )
        print(f"  {key:46s}" + cells)


# -- the reference: a loop over single units --------------------------------------------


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
                kernel="eager",
            )
            nodes[name] = Wire(unit, ["lidar"])
        nodes["critic"] = Wire(TDCritic(alpha=0.1, normalize_step=True), features)
        nodes["agent"] = Wire(QLambda(1, n_primitives, alpha=0.1, normalize_step=True), features)
        for p in range(n_primitives):
            units = [f"b{p}_{j}" for j in range(50)]
            for name in units:
                nodes[name] = Wire(
                    BernoulliActor(1, state_independent=True, kernel="eager"), [], critic="critic"
                )
            nodes[f"p{p}"] = Wire(Concat(), units)  # primitive p: its 50 units side by side
        sources = [f"p{p}" for p in range(n_primitives)]
        nodes["action"] = Wire(Multiplexer(gate_credit=False), ["agent", *sources])
        self.network = CoagentNetwork(nodes, output="action")


def unit_loop_rate(steps: int) -> float:
    env, _ = paper_setup(1, "cpu")
    loop = UnitLoop().network.setup(
        env.single_observation_space, env.single_action_space, batch_size=1
    )
    best, _ = time_steps(env, loop, steps, repeats=1)
    return 1.0 / best


# -- the busy machine ------------------------------------------------------------------


def busy_rates(trials: int, device: str, steps: int, rounds: int) -> dict[str, list[float]]:
    """Sustained trial-steps/s of whole runs of ``steps`` steps at each thread setting,
    in ``rounds`` interleaved rounds (so that a change of load hits every setting):
    ``default`` is torch's own setting (the process's, before anything sets it)."""
    default = torch.get_num_threads()
    env, net = paper_setup(trials, device)
    action = run_steps(env, net, net.act(env.reset(seed=0)), 20)
    rates: dict[str, list[float]] = {"default": [], "threads_1": [], "threads_2": []}
    for _ in range(rounds):
        for name, threads in (("default", default), ("threads_1", 1), ("threads_2", 2)):
            torch.set_num_threads(threads)
            start = time.perf_counter()
            action = run_steps(env, net, action, steps)
            rates[name].append(trials * steps / (time.perf_counter() - start))
    return rates


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def busy_machine(train_steps: int, steps_1: int, steps_32: int, rounds: int = 5, log=print):
    """Sustained rates at the defaults and explicit threads while two torch jobs compete.

    The network: one process per batch size runs every setting in turn,
    ``rounds`` times (medians). ``train.py``: its README form (``threads=2``)
    and ``threads=1``, alternately, three runs each (medians).
    """
    competitors = [
        subprocess.Popen([sys.executable, "-c", COMPETITOR], stdout=subprocess.DEVNULL)
        for _ in range(2)
    ]
    results: dict = {}
    try:
        time.sleep(2.0)  # let them get going
        for trials, steps in ((1, steps_1), (32, steps_32)):
            rates = _child(["--child", "busy", str(trials), str(steps), "--rounds", str(rounds)],
                           None)  # fmt: skip
            medians = {name: _median(v) for name, v in rates.items()}
            best = max(medians["threads_1"], medians["threads_2"])
            results[f"busy_{trials}"] = {
                **{name: round(v, 1) for name, v in medians.items()},
                "best_over_default": round(best / medians["default"], 2),
                "runs": {name: [round(x) for x in v] for name, v in rates.items()},
            }
            ratio = results[f"busy_{trials}"]["best_over_default"]
            figures = ", ".join(f"{k} {v:,.0f}" for k, v in medians.items())
            log(f"  busy, {trials} trial(s): {figures} trial-steps/s; best / default {ratio}")
        train = {"default_threads_2": [], "threads_1": []}
        for _ in range(3):
            for name, threads in (("default_threads_2", 2), ("threads_1", 1)):
                train[name].append(train_rate(threads, train_steps)["trial_steps_per_s"])
        medians = {name: _median(v) for name, v in train.items()}
        results["busy_train"] = {
            **medians,
            "best_over_default": round(max(medians.values()) / medians["default_threads_2"], 2),
            "runs": train,
        }
        ratio = results["busy_train"]["best_over_default"]
        log(
            f"  busy, train.py (30 trials, {train_steps} steps): threads=2 (README) "
            f"{medians['default_threads_2']:,.0f}, threads=1 {medians['threads_1']:,.0f} "
            f"trial-steps/s; best / default {ratio}"
        )
    finally:
        for process in competitors:
            process.kill()
            process.wait()
    return results


# -- the command -------------------------------------------------------------------------


def _run_child(args) -> None:
    """The measurements made in a process of their own (``--child``)."""
    kind, trials, steps = args.child[0], int(args.child[1]), int(args.child[2])
    if kind == "size":
        out = measure_size(trials, args.device, steps, args.repeats, args.budget)
    elif kind == "sustained":
        out = {"trial_steps_per_s": sustained_rate(trials, args.device, steps)}
    elif kind == "loop":
        out = {"unit_loop_steps_per_s": unit_loop_rate(steps)}
    elif kind == "busy":
        out = busy_rates(trials, args.device, steps, args.rounds)
    else:
        raise SystemExit(f"unknown --child {kind}")
    print(json.dumps(out))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        prog="python -m coagents.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (the figures' lines go to stderr as each part ends)",
    )
    parser.add_argument("--steps", type=int, default=20, help="timed steps per repeat")
    parser.add_argument("--repeats", type=int, default=40, help="repeats (the best counts)")
    parser.add_argument(
        "--budget", type=float, default=6.0, help="seconds per size at most (after 3 repeats)"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: torch's, one per core)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--trials", type=int, nargs="+", default=None, help="batch sizes (default 1 32 128 512)"
    )
    parser.add_argument("--loop-steps", type=int, default=3, help="steps for the unit loop")
    parser.add_argument("--train-steps", type=int, default=3000, help="steps per trial, train.py")
    parser.add_argument("--skip", default="", help=f"parts to leave out, of {','.join(PARTS)}")
    parser.add_argument(
        "--experiment", action="store_true", help="also time the whole paper_fig2 run"
    )
    parser.add_argument(
        "--breakdown", action="store_true", help="print where a step's time goes instead"
    )
    parser.add_argument(
        "--trainer-breakdown",
        action="store_true",
        help="print where a step of train.py's loop goes instead (--trials, --train-steps)",
    )
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--rounds", type=int, default=5, help="busy machine: rounds per setting")
    parser.add_argument(
        "--processes",
        type=int,
        default=1,
        help="sizes: measure each in this many fresh processes and report the median one",
    )
    args = parser.parse_args(argv)
    trials = args.trials or ([1, 32] if args.breakdown else [1, 32, 128, 512])
    if any(b < 1 for b in trials):
        parser.error(f"--trials must be positive batch sizes, got {trials}")
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    if args.processes < 1:
        parser.error(f"--processes must be >= 1, got {args.processes}")
    if args.steps < 1 or args.repeats < 1:
        parser.error(f"--steps and --repeats must be >= 1, got {args.steps} and {args.repeats}")
    skip = {p for p in args.skip.split(",") if p}
    if skip - set(PARTS):
        parser.error(f"--skip takes parts of {list(PARTS)}, got {sorted(skip - set(PARTS))}")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    if args.child:
        _run_child(args)
        return {}
    if args.trainer_breakdown:
        sizes = args.trials or [1, 30]
        tables = {b: trainer_breakdown(b, args.train_steps) for b in sizes}
        if args.json:
            print(json.dumps({str(b): t for b, t in tables.items()}))
        else:
            print_breakdown(tables, "train.py +experiment=paper_fig2")
        return tables
    if args.breakdown:
        steps = args.steps * args.repeats  # one window: the parts are timed together
        tables = {b: breakdown(b, args.device, steps) for b in trials}
        if args.json:
            print(json.dumps({str(b): t for b, t in tables.items()}))
        else:
            print_breakdown(tables)
        return tables

    # (with --json the figures' lines go to stderr as each part ends, the JSON alone to
    # stdout: a full run takes minutes, and a silent one looks hung)
    log = functools.partial(print, file=sys.stderr, flush=True) if args.json else print
    threads = torch.get_num_threads()
    results: dict = {
        "device": args.device,
        "threads": threads,
        "torch": torch.__version__,
        "cpus": os.cpu_count(),
        "cpu": cpu_model(),
        "vector_paths": vector_paths(),
        "date": time.strftime("%Y-%m-%d"),
    }
    log(
        f"paper network (1000 features, 10 x 50 primitives) on the batched LIDAR room, "
        f"{args.device}, {threads} thread(s); {results['cpu']}, {results['cpus']} CPUs, "
        f"kernels' vector paths: {results['vector_paths'] or 'none (no kernels)'}:"
    )
    common = ["--steps", str(args.steps), "--repeats", str(args.repeats), "--device", args.device]
    common += ["--budget", str(args.budget)]
    if "sizes" not in skip:
        for b in trials:
            size = _median_process(
                [*common, "--child", "size", str(b), str(args.steps)], args.threads, args.processes
            )
            results[f"size_{b}"] = size
            results[f"trial_steps_per_s_{b}"] = size["trial_steps_per_s"]
            results[f"bound_fraction_{b}"] = size["bound_fraction"]
            results[f"peak_rss_mib_{b}"] = size["peak_rss_mib"]
            bound = ""
            if size["bound_fraction"] is not None:
                bound = f", bound {size['bound_us']:,.0f} us = {size['bound_fraction']:.2f} of it"
            log(
                f"  {b:4d} trial(s)  {size['trial_steps_per_s']:>10,.0f} trial-steps/s "
                f"(best; sustained {size['sustained_trial_steps_per_s']:,.0f}), "
                f"{size['us_per_step']:,.0f} us/step{bound}, "
                f"peak RSS {size['peak_rss_mib']:,.0f} MiB"
            )
            if args.processes > 1:
                rates = ", ".join(f"{r:,.0f}" for r in sorted(size["process_rates"]))
                log(f"        the median of {args.processes} fresh processes: {rates}")
        results["kernels"] = results[f"size_{trials[0]}"]["kernels"]
        if 1 in trials:
            results["steps_per_s_1"] = results["trial_steps_per_s_1"]
        rss = [(b, results[f"peak_rss_mib_{b}"]) for b in trials]
        if len(rss) >= 2:
            (b0, m0), (b1, m1) = rss[0], rss[-1]
            results["rss_mib_per_trial"] = round((m1 - m0) / (b1 - b0), 3)
            log(f"  memory: {results['rss_mib_per_trial']:.2f} MiB per trial beyond {b0}")
    if "loop" not in skip and args.device == "cpu":
        loop = _child(["--child", "loop", "1", str(args.loop_steps)], args.threads)
        results["unit_loop_steps_per_s"] = round(loop["unit_loop_steps_per_s"], 2)
        if "steps_per_s_1" in results:
            results["speedup_vs_unit_loop"] = round(
                results["steps_per_s_1"] / loop["unit_loop_steps_per_s"], 1
            )
        log(
            f"  per-unit Python loop {results['unit_loop_steps_per_s']:>10,.1f} steps/s"
            + (
                f" (vectorised: {results['speedup_vs_unit_loop']:,.0f}x faster)"
                if "speedup_vs_unit_loop" in results
                else ""
            )
        )
    if "train" not in skip and args.device == "cpu":
        steps = args.train_steps
        network = _child(["--child", "sustained", "30", str(steps)], 2)["trial_steps_per_s"]
        train = train_rate(2, steps)["trial_steps_per_s"]
        results["network_trial_steps_per_s_30"] = round(network, 1)
        results["train_trial_steps_per_s_30"] = train
        results["trainer_overhead_us_per_step"] = round(1e6 * 30 * (1 / train - 1 / network), 1)
        log(
            f"  30 trials, {steps} steps: network alone {network:,.0f} trial-steps/s, "
            f"train.py {train:,.0f}: the trainer adds "
            f"{results['trainer_overhead_us_per_step']:,.0f} us per step"
        )
    if args.experiment and args.device == "cpu":
        with tempfile.TemporaryDirectory(prefix="coagents-bench-") as tmp:
            command = [sys.executable, str(ROOT / "train.py"), "+experiment=paper_fig2"]
            command += ["threads=2", "logger.progress=false", f"hydra.run.dir={tmp}/run"]
            start = time.perf_counter()
            subprocess.run(command, capture_output=True, text=True, cwd=ROOT, check=True)
            process_seconds = time.perf_counter() - start
            summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
        results["paper_fig2_wall_s"] = summary["wall_seconds"]
        results["paper_fig2_process_s"] = round(process_seconds, 1)
        results["paper_fig2_trial_steps_per_s"] = summary["trial_steps_per_second"]
        log(
            f"  train.py +experiment=paper_fig2 threads=2: {summary['wall_seconds']:,.1f} s "
            f"({process_seconds:,.1f} s with start-up), "
            f"{summary['trial_steps_per_second']:,.0f} trial-steps/s"
        )
    if "busy" not in skip and args.device == "cpu":
        log("  busy machine (two multi-threaded torch jobs running beside):")
        results.update(
            busy_machine(min(args.train_steps, 1500), 3000, 300, rounds=args.rounds, log=log)
        )
    if args.json:
        print(json.dumps(results))
    return results


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
