"""Benchmark: world-steps per second of the single room and the batched rooms.

Run ``python -m envs.bench`` for a table or ``python -m envs.bench --json``
for one JSON object with the keys ``single_steps_per_s``,
``batched_1_world_steps_per_s``, ``batched_32_world_steps_per_s`` and
``batched_1024_world_steps_per_s``.

What is timed:

* single room: :meth:`LidarRoomEnv.step` on the raw environment (no
  Gymnasium wrappers), default parameters (10% global noise), original task,
  with random int8 actions (as ``MultiBinary.sample`` gives) drawn before the
  timed loop; a terminated episode is reset inside the loop, as a trainer
  would.
* batched rooms: :meth:`BatchedLidarRoom.step` on CPU with ``N`` rooms,
  ``SAME_STEP`` autoreset (the trainer's mode), default ``validate=True``,
  actions a pool of 64 pre-drawn float32 0/1 tensors ``[N, 50]`` (what
  ``torch.bernoulli`` gives) cycled through. A world-step is one room
  advancing one step, so the rate is ``N * steps / seconds``.

Each figure is the best of three timed runs of at least ``--min-time``
seconds each, after a warm-up. ``--threads N`` sets torch's intra-op threads
first: large batches (N = 1024) parallelise across threads, and on a machine
whose cores are busy with other work that can make them 100 times slower
than with one thread.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from envs.batched_room import BatchedLidarRoom
from envs.lidar_room import LidarRoomEnv
from envs.room_config import N_ACTUATORS

BATCH_SIZES = (1, 32, 1024)


def _rate(run: Callable[[int], None], steps_per_unit: int, min_time: float) -> float:
    """Best-of-three units per second of ``run(k)``, which performs ``k`` steps."""
    run(10)  # warm-up
    k = 16
    while True:  # grow k until one run takes min_time
        start = time.perf_counter()
        run(k)
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            break
        k = max(2 * k, int(k * 1.2 * min_time / max(elapsed, 1e-9)))
    best = elapsed
    for _ in range(2):
        start = time.perf_counter()
        run(k)
        best = min(best, time.perf_counter() - start)
    return k * steps_per_unit / best


def single_steps_per_s(min_time: float = 1.0, seed: int = 0) -> float:
    """Steps per second of one :class:`LidarRoomEnv`."""
    env = LidarRoomEnv()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pool = rng.integers(0, 2, size=(4096, N_ACTUATORS), dtype=np.int8)
    actions = list(pool)  # row views, built before timing

    def run(k: int) -> None:
        step, reset = env.step, env.reset
        n = len(actions)
        for i in range(k):
            if step(actions[i % n])[2]:
                reset()

    return _rate(run, 1, min_time)


def batched_world_steps_per_s(num_envs: int, min_time: float = 1.0, seed: int = 0) -> float:
    """World-steps per second of a CPU :class:`BatchedLidarRoom` with ``num_envs`` rooms."""
    env = BatchedLidarRoom(num_envs, device="cpu", autoreset_mode=AutoresetMode.SAME_STEP)
    env.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    pool = [
        torch.randint(0, 2, (num_envs, N_ACTUATORS), generator=gen).to(torch.float32)
        for _ in range(64)
    ]

    def run(k: int) -> None:
        step = env.step
        n = len(pool)
        for i in range(k):
            step(pool[i % n])

    return _rate(run, num_envs, min_time)


def run_all(min_time: float = 1.0) -> dict[str, float]:
    """All figures, keyed as in the ``--json`` output."""
    results = {"single_steps_per_s": single_steps_per_s(min_time)}
    for n in BATCH_SIZES:
        results[f"batched_{n}_world_steps_per_s"] = batched_world_steps_per_s(n, min_time)
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--min-time", type=float, default=1.0, help="seconds per timed run (default 1.0)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch intra-op threads (default: torch's own setting); 1 is often faster "
        "for large batches on a busy machine",
    )
    args = parser.parse_args(argv)
    if args.min_time <= 0:
        parser.error("--min-time must be positive")
    if args.threads is not None:
        if args.threads < 1:
            parser.error("--threads must be >= 1")
        torch.set_num_threads(args.threads)
    results = run_all(args.min_time)
    if args.json:
        print(json.dumps(results))
        return
    print(
        f"LIDAR room benchmark ({platform.processor() or platform.machine()}, "
        f"torch {torch.__version__}, intra-op threads: {torch.get_num_threads()})"
    )
    print(f"  single env (numpy)         {results['single_steps_per_s']:>14,.0f} steps/s")
    for n in BATCH_SIZES:
        rate = results[f"batched_{n}_world_steps_per_s"]
        print(f"  batched env, N = {n:<5d}     {rate:>14,.0f} world-steps/s")


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
