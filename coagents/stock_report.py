"""The stock-task results table and learning curves: ``python -m coagents.stock_report RUN...``.

Reads finished run directories (of ``python train.py +experiment=stock_<task>``
and the same with ``baseline=random``; docs/stock_tasks.md) and writes:

- ``table.md``: one row per task: the env steps per trial (the budget,
  ``trainer.trial_step_cap``), the trials, the final greedy evaluation return
  of the learner and of the random policy as mean ± standard error over the
  trials, the seed and the command of each run;
- ``results.json``: the same numbers, with every trial's mean;
- ``learning_curves.png``: one panel per task: the greedy evaluation return
  (mean ± s.e. over trials) against env steps per trial at every evaluation
  round of the learner, the random policy's final evaluation as a band.

What a number is: a trial's evaluation score is the mean return of its
``trainer.eval_episodes`` greedy episodes in one evaluation round (on the
trainer's separate evaluation env; coagents/trainer.py). The *final*
evaluation is the last round, run when every trial has spent its budget. Its
mean ± s.e. is over the trials (n = trials; s.e. = sample sd / sqrt(n)), as
``summary.json``'s ``final_eval`` says, which this report checks it agrees with.

Only data is read (YAML, JSON lines); nothing in a run directory runs code.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coagents.metrics import read_metrics  # noqa: E402
from coagents.plot import save_figure  # noqa: E402
from coagents.run_dir import STOPPED, read_data, run_status  # noqa: E402

#: the stock tasks in the order of the README's table
TASK_ORDER = (
    "CartPole-v1",
    "Acrobot-v1",
    "MountainCar-v0",
    "MountainCarContinuous-v0",
    "Pendulum-v1",
)
#: command-line overrides that only say where and how loudly a run writes
QUIET_PREFIXES = ("hydra.", "logger.", "threads=")


@dataclass
class Run:
    """What the report needs of one run directory."""

    path: Path
    env_id: str
    learner: str  # "random" for the random policy, else the network's / baseline's name
    seed: int
    trials: int
    budget: int | None  # env steps per trial (trainer.trial_step_cap)
    command: str
    #: (env steps per trial, per-trial mean eval returns [trials]) per evaluation round
    rounds: list[tuple[int, np.ndarray]] = field(default_factory=list)

    @property
    def final(self) -> np.ndarray:
        """Per-trial mean returns of the last evaluation round ``[trials]``."""
        return self.rounds[-1][1]

    @property
    def mean(self) -> float:
        return float(self.final.mean())

    @property
    def sem(self) -> float:
        n = len(self.final)
        return float(self.final.std(ddof=1) / math.sqrt(n)) if n > 1 else 0.0


def learner_name(cfg: dict) -> str:
    """``random`` for the random policy, else the baseline's or network's class name."""
    baseline = cfg.get("baseline")
    target = (baseline or cfg.get("network") or {}).get("_target_", "?")
    if target.endswith("RandomPolicy"):
        return "random"
    return target.rpartition(".")[2]


def command_of(path: Path) -> str:
    """``python train.py`` with the run's overrides, less where and how loudly it wrote."""
    overrides = read_data(path / ".hydra" / "overrides.yaml") or []
    kept = [o for o in overrides if not str(o).startswith(QUIET_PREFIXES)]
    return " ".join(["python train.py", *map(str, kept)])


def read_run(path: str | Path) -> Run:
    """The run in ``path``; raises ``ValueError`` naming the file if it is not a complete
    run (:func:`coagents.run_dir.run_status`) with evaluation rounds."""
    path = Path(path)
    config_file = path / ".hydra" / "config.yaml"
    if not config_file.is_file():
        raise ValueError(f"{path}: not a run directory (no {config_file})")
    cfg = read_data(config_file)
    summary_file = path / "summary.json"
    if not summary_file.is_file():
        raise ValueError(f"{path}: the run has not finished (no {summary_file})")
    summary = read_data(summary_file)
    status = run_status(path)  # (a diverged run's summary says interrupted too)
    if status.state == STOPPED:
        raise ValueError(f"{summary_file}: the run was interrupted ({status.detail}); resume it")
    if not status.complete:
        raise ValueError(f"{path}: the run is {status}; the report reads finished runs only")
    eval_file = path / "eval" / "metrics.jsonl"
    if not eval_file.is_file():
        raise ValueError(f"{path}: no evaluation rounds ({eval_file}); set trainer.eval_every")
    rows = read_metrics(eval_file)
    trials = int(cfg["trainer"]["trials"])
    run = Run(
        path=path,
        env_id=str(cfg["env"]["id"]),
        learner=learner_name(cfg),
        seed=int(cfg["seed"]),
        trials=trials,
        budget=cfg["trainer"].get("trial_step_cap"),
        command=command_of(path),
    )
    for k in sorted({r["round"] for r in rows}):
        returns = [[] for _ in range(trials)]
        steps = {r["global_step"] for r in rows if r["round"] == k}
        for r in rows:
            if r["round"] == k:
                returns[r["trial"]].append(r["return"])
        if any(not v for v in returns):
            raise ValueError(f"{eval_file}: round {k} lacks episodes of some trial")
        run.rounds.append((max(steps), np.array([np.mean(v) for v in returns])))
    final = summary.get("final_eval")
    if final is not None and not math.isclose(final["return_mean"], run.mean, rel_tol=1e-9):
        raise ValueError(
            f"{path}: summary.json's final_eval ({final['return_mean']}) is not the mean of "
            f"the last round of {eval_file} ({run.mean})"
        )
    return run


def pair_runs(runs: list[Run]) -> dict[str, dict[str, Run]]:
    """``{env id: {"learner": run, "random": run}}``; two runs of one kind for a task fail."""
    tasks: dict[str, dict[str, Run]] = {}
    for run in runs:
        kind = "random" if run.learner == "random" else "learner"
        slot = tasks.setdefault(run.env_id, {})
        if kind in slot:
            raise ValueError(
                f"two {kind} runs for {run.env_id}: {slot[kind].path} and {run.path}; give one"
            )
        slot[kind] = run
    order = {t: i for i, t in enumerate(TASK_ORDER)}
    return dict(sorted(tasks.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))


def fmt(run: Run | None) -> str:
    if run is None:
        return "–"
    # to the standard error's first significant digit (at most 2 decimals)
    sem = run.sem
    digits = 0 if sem == 0 or sem >= 1 else min(2, -math.floor(math.log10(sem)))
    return f"{run.mean:.{digits}f} ± {run.sem:.{digits}f}"


def table(tasks: dict[str, dict[str, Run]]) -> str:
    """The markdown table (module docs)."""
    lines = [
        "| task | env steps per trial | trials | learner: final greedy eval return "
        "(mean ± s.e.) | random policy | seed | commands |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id, pair in tasks.items():
        learner, random = pair.get("learner"), pair.get("random")
        ref = learner or random
        budget = f"{ref.budget:,}" if ref.budget else "–"
        commands = "<br>".join(f"`{r.command}`" for r in (learner, random) if r is not None)
        lines.append(
            f"| {env_id} | {budget} | {ref.trials} | {fmt(learner)} | {fmt(random)} | "
            f"{ref.seed} | {commands} |"
        )
    return "\n".join(lines) + "\n"


def results(tasks: dict[str, dict[str, Run]]) -> dict:
    """The numbers of the table, per task and kind, with each trial's final mean."""
    out = {}
    for env_id, pair in tasks.items():
        out[env_id] = {
            kind: {
                "mean": run.mean,
                "sem": run.sem,
                "trials": run.trials,
                "per_trial": run.final.tolist(),
                "budget": run.budget,
                "seed": run.seed,
                "learner": run.learner,
                "command": run.command,
                "run": str(run.path),
            }
            for kind, run in pair.items()
        }
    return out


def figure(tasks: dict[str, dict[str, Run]]):
    """One panel per task: the learner's evaluation curve and the random policy's band."""
    n = len(tasks)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    for ax, (env_id, pair) in zip(axes.flat, tasks.items(), strict=False):
        learner, random = pair.get("learner"), pair.get("random")
        if learner is not None:
            steps = np.array([s for s, _ in learner.rounds])
            per = np.stack([v for _, v in learner.rounds])  # [rounds, trials]
            mean = per.mean(1)
            sem = per.std(1, ddof=1) / math.sqrt(per.shape[1]) if per.shape[1] > 1 else 0 * mean
            (line,) = ax.plot(steps, mean, marker=".", lw=1.2, label=f"{learner.learner}")
            ax.fill_between(steps, mean - sem, mean + sem, color=line.get_color(), alpha=0.25)
        if random is not None:
            span = learner.rounds[-1][0] if learner is not None else random.rounds[-1][0]
            ax.axhline(random.mean, color="0.4", ls="--", lw=1.0, label="random policy")
            ax.fill_between(
                [0, span], random.mean - random.sem, random.mean + random.sem,
                color="0.4", alpha=0.15, lw=0,
            )  # fmt: skip
        ref = learner or random
        ax.set_title(f"{env_id} ({ref.trials} trials, seed {ref.seed})", fontsize=10)
        ax.set_xlabel("env steps per trial")
        ax.set_ylabel("greedy eval return")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best", frameon=False)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.text(
        0.01, -0.01,
        "mean ± s.e. over trials of each trial's mean greedy evaluation return "
        "(trainer.eval_episodes episodes per round); random policy: its final evaluation",
        fontsize=8,
    )  # fmt: skip
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m coagents.stock_report", description=__doc__)
    parser.add_argument("runs", nargs="+", type=Path, help="finished run directories")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    args = parser.parse_args(argv)
    try:
        tasks = pair_runs([read_run(p) for p in args.runs])
    except (ValueError, FileNotFoundError) as error:
        parser.exit(2, f"stock_report: {error}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table(tasks))
    numbers = results(tasks)
    (args.out / "results.json").write_text(json.dumps(numbers, indent=2) + "\n")
    save_figure(figure(tasks), args.out / "learning_curves.png")
    print(table(tasks), end="")
    print(f"wrote {args.out / 'table.md'}, results.json, learning_curves.png")
    return numbers


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
