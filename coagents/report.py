"""The paper's case-study figures and numbers, regenerated from run directories.

    python -m coagents.report --original RUN_CN --modified RUN_CN_MOD \\
        --control RUN_COIN [--hyperplanes RUN_HYPERPLANES] \\
        [--baseline K&S=RUN_KS --baseline NAC=RUN_NAC] --out docs/results

Writes, into ``--out``:

- ``figure2.png``: steps to goal against episode, mean +- standard error
  across trials, log y, a 10-episode moving average (the paper's Figure 2),
  for every run given;
- ``figure3_original.png`` / ``figure3_modified.png``: the learned motor
  primitives of one trial of each task (the paper's Figure 3), each with its
  thresholded and its expected speed;
- ``results.md``: the table of speeds next to the paper's, steps to goal next
  to the straight-line optimum, the control's ratio, the censored episodes
  counted, the trials that failed or hit a step cap, and each experiment's
  wall time.

Definitions used in the table (also in docs/paper_network.md):

- **commanded speed** (the paper's "average movement speed"): the noise-free
  speed ``|action_velocity(a)|`` of the actuator pattern the agent executed
  (what the actuators command; walls and the velocity noise ignored),
  averaged over every step of the last 100 episodes of each trial, then over
  trials, with the standard error across trials; also the episode-weighted
  mean (each episode's mean speed, averaged). Each executed pattern is a draw
  of the primitive the agent selected, so this is the **usage-weighted** mean
  of the primitives' expected speeds (each primitive weighted by how often it
  was selected).
- **speed moved**: the speed the agent actually moved at, ``|p' - p| / dt``
  (walls and the velocity noise included), averaged the same way.
- **primitive speed, unweighted**: the mean over the ten primitives (and the
  trials) of each one's expected speed (the mean noise-free speed of its
  Bernoulli draws) at the end of training, every primitive counting once
  whether the agent uses it or not.
- **steps to goal**: mean episode length over the last 100 episodes, next to
  the mean of ``ceil((|p0 - (5, 5)| - 1) / 0.398)`` over the same episodes: the
  steps an agent moving straight at the maximum speed 3.98 would need from the
  same start states.
- **censored episodes**: the episode a trial had in progress when it failed or
  hit its step cap (``"censored": true`` in ``metrics.jsonl``). It is counted
  like any other, in the curves (at its episode index) and in the last-100
  figures (as the trial's last episode), with the steps it had taken: a lower
  bound of its length, so a run with censored episodes reports a lower bound
  of its steps to goal. The table says how many there are.

**Complete runs only.** A run that is not complete
(:func:`coagents.run_dir.run_status`: it failed, diverged, was stopped, or is
still running or was killed) is refused, naming it and why, before anything is
written; with ``--allow-incomplete`` it is reported, its row marked
(``CN [stopped]``) and a line under the table counting and naming such runs
(``results.json``: ``"incomplete"``, its state).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from coagents.checkpoint import write_text_atomic
from coagents.errors import CheckpointError, RunDirError
from coagents.metrics import read_metrics
from coagents.plot import PlotError, episode_matrix, plot_primitives, plot_steps, table_rows
from coagents.run_dir import read_data, run_status

PAPER_SPEED = {"original": 2.91, "modified": 3.03}
RANDOM_SPEED = {"original": 0.78, "modified": 1.02}
MAX_SPEED = 3.98


def last_episodes(rows: list[dict], count: int = 100) -> list[dict]:
    """Each trial's last ``count`` episodes."""
    last = {}
    for row in rows:
        last[row["trial"]] = max(last.get(row["trial"], -1), row["episode"])
    return [r for r in rows if r["episode"] > last[r["trial"]] - count]


def _mean_sem(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (0 for a single value)."""
    a = np.asarray(values, dtype=float)
    sem = float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else 0.0
    return float(a.mean()), sem


def run_numbers(run: Path, count: int = 100) -> dict:
    """The table's figures for one run directory (see the module docstring)."""
    rows = read_metrics(run)
    tail = last_episodes(rows, count)
    summary = read_data(run / "summary.json") if (run / "summary.json").is_file() else {}
    trials = sorted({r["trial"] for r in rows})
    per_trial = {t: [r for r in tail if r["trial"] == t] for t in trials}
    per_trial_all = {t: [r for r in rows if r["trial"] == t] for t in trials}
    steps, steps_sem = _mean_sem([np.mean([r["steps"] for r in rs]) for rs in per_trial.values()])
    out = {
        "censored_last": sum(bool(r.get("censored")) for r in tail),
        "censored": sum(bool(r.get("censored")) for r in rows),
        "trials": len(trials),
        # finished episodes (a censored one is counted in the figures, not here)
        "episodes": max(_finished(rs) for rs in per_trial_all.values()),
        "episodes_min": min(_finished(rs) for rs in per_trial_all.values()),
        "steps_last": steps,
        "steps_last_sem": steps_sem,
        "failed": summary.get("failed_trials", []),
        "step_capped": summary.get("step_capped_trials", []),
        "wall_seconds": summary.get("wall_seconds"),
        "steps_per_trial": float(np.nansum(episode_matrix(rows), axis=1).mean()),
    }
    # step-weighted within a trial (every executed step counts once), then the
    # mean over trials; the episode-weighted figure for comparison
    if "speed" in tail[0]:
        out["speed"], out["speed_sem"] = _mean_sem(_step_weighted(per_trial, "speed"))
        out["speed_per_episode"] = float(np.mean([r["speed"] for r in tail]))
        out["straight_last"] = float(np.mean([r["straight_steps"] for r in tail]))
    if "moved_speed" in tail[0]:
        out["moved_speed"], out["moved_speed_sem"] = _mean_sem(
            _step_weighted(per_trial, "moved_speed")
        )
    if "primitive_speeds" in summary:
        out["primitive_speed_mean"] = float(np.mean(summary["primitive_speeds"]))
        out["primitive_speed_best"] = float(np.mean(np.max(summary["primitive_speeds"], 1)))
    return out


def _finished(rows: list[dict]) -> int:
    """Episodes a trial finished: one more than its last uncensored episode's index."""
    return 1 + max((r["episode"] for r in rows if not r.get("censored")), default=-1)


def _step_weighted(per_trial: dict[int, list[dict]], key: str) -> list[float]:
    """Per trial: the mean of ``key`` over every step of its episodes (length-weighted)."""
    return [
        sum(r[key] * r["steps"] for r in rs) / max(sum(r["steps"] for r in rs), 1)
        for rs in per_trial.values()
    ]


def _fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


COIN, HYPERPLANES = "random features (coin)", "random hyperplanes"
CONTROLS = {
    COIN: "the paper: the agent failed to learn",
    HYPERPLANES: "fixed informative random projections",
}


def table(numbers: dict[str, dict]) -> str:
    """The results table (markdown)."""
    lines = [
        "| run | trials x episodes | commanded speed (usage-weighted), last 100 ep. (± s.e.) "
        "| episode-weighted | paper | random | speed moved, last 100 ep. (± s.e.) "
        "| primitive speed, unweighted | steps to goal, last 100 ep. (± s.e.) "
        "| straight-line steps | ratio | censored episodes (last 100 / all) "
        "| failed / capped trials | wall time |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, n in numbers.items():
        row_label = f"{label} [{n['incomplete']}]" if n.get("incomplete") else label
        task = "modified" if "modified" in label.lower() else "original"
        paper = PAPER_SPEED[task] if label.startswith("CN") else None
        straight = n.get("straight_last")
        ratio = n["steps_last"] / straight if straight else None
        wall = n["wall_seconds"] / 60 if n.get("wall_seconds") else None
        episodes = f"{n['episodes']}"
        if n.get("episodes_min", n["episodes"]) < n["episodes"]:
            episodes = f"{n['episodes_min']}-{n['episodes']}"
        speed = _fmt(n.get("speed"))
        if n.get("speed_sem"):
            speed += f" ± {n['speed_sem']:.2f}"
        moved = _fmt(n.get("moved_speed"))
        if n.get("moved_speed_sem"):
            moved += f" ± {n['moved_speed_sem']:.2f}"
        steps = _fmt(n["steps_last"], 1)
        if n.get("steps_last_sem"):
            steps += f" ± {n['steps_last_sem']:.1f}"
        cells = [
            row_label,
            f"{n['trials']} x {episodes}",
            speed,
            _fmt(n.get("speed_per_episode")),
            _fmt(paper),
            _fmt(RANDOM_SPEED[task]),
            moved,
            _fmt(n.get("primitive_speed_mean")),
            steps,
            _fmt(straight, 1),
            _fmt(ratio),
            f"{n.get('censored_last', 0)} / {n.get('censored', 0)}",
            f"{len(n['failed'])} / {len(n['step_capped'])}",
            "-" if wall is None else f"{wall:.1f} min",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Maximum possible speed: {MAX_SPEED} (both tasks).")
    incomplete = {label: n for label, n in numbers.items() if n.get("incomplete")}
    if incomplete:
        lines.append(
            f"Not complete: {len(incomplete)} of {len(numbers)} runs (their rows are marked; "
            "their figures are of the episodes run so far): "
            + "; ".join(f"{label}: {n['incomplete_detail']}" for label, n in incomplete.items())
            + "."
        )
    if any(n.get("censored") for n in numbers.values()):
        lines.append(
            "Censored episodes (in progress when their trial failed or hit its step cap) are "
            "counted with the steps they had taken: those runs' steps to goal are lower bounds."
        )
    for label, note in CONTROLS.items():
        if label in numbers and "CN" in numbers:
            ratio = numbers[label]["steps_last"] / numbers["CN"]["steps_last"]
            lines.append(
                f"Control '{label}': final steps to goal {ratio:.1f}x the coagent network's "
                f"({note})."
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(
        prog="python -m coagents.report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--original", type=Path, required=True, help="CN on LidarRoom-v0")
    parser.add_argument("--modified", type=Path, help="CN on LidarRoomModified-v0")
    parser.add_argument("--control", type=Path, help="coin random features, original task")
    parser.add_argument(
        "--hyperplanes", type=Path, help="fixed random hyperplane features, original task"
    )
    parser.add_argument(
        "--baseline",
        action="append",
        default=[],
        metavar="LABEL=RUN",
        help="a baseline run to overlay (repeatable)",
    )
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    parser.add_argument("--smooth", type=int, default=10)
    parser.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="report runs that failed, diverged, were stopped or are still running, marked",
    )
    args = parser.parse_args(argv)

    runs = {"CN": args.original}
    if args.modified:
        runs["CN' (modified)"] = args.modified
    if args.control:
        runs[COIN] = args.control
    if args.hyperplanes:
        runs[HYPERPLANES] = args.hyperplanes
    for item in args.baseline:
        label, _, path = item.partition("=")
        if not path:
            parser.error(f"--baseline wants LABEL=RUN, got {item!r}")
        runs[label] = Path(path)
    if args.smooth < 1:
        parser.error(f"--smooth must be >= 1, got {args.smooth}")
    tables = {}
    for label, path in runs.items():
        if not (path / "metrics.jsonl").is_file():
            parser.error(f"{label}: no metrics.jsonl in {path}")
        try:
            tables[label] = table_rows(path)
        except RunDirError as error:
            parser.error(f"{label}: {error}")
        if not tables[label]:
            parser.error(f"{label}: {path / 'metrics.jsonl'} has no finished episode yet")
    statuses = {label: run_status(path) for label, path in runs.items()}
    incomplete = {label: status for label, status in statuses.items() if not status.complete}
    if incomplete and not args.allow_incomplete:
        parser.error(
            f"{len(incomplete)} of {len(runs)} runs are not complete: "
            + "; ".join(
                f"{label}: {runs[label]} is {status}" for label, status in incomplete.items()
            )
            + "; finish (resume) them, or pass --allow-incomplete to report them marked"
        )
    try:
        text = _write(args, runs, tables, incomplete)
    except (PlotError, CheckpointError, RunDirError) as error:  # a damaged checkpoint or file
        print(f"[report] {' '.join(str(error).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as error:  # a read-only or full disk
        print(
            f"[report] cannot write {error.filename or args.out}: {error.strerror or error} "
            "(choose a writable directory with --out)",
            file=sys.stderr,
        )
        raise SystemExit(4) from None
    print(text)
    return text


def _write(args, runs: dict[str, Path], tables: dict[str, list[dict]], incomplete=None) -> str:
    """The figures and the table of :func:`main`, written into ``args.out``
    (``incomplete``: label -> :class:`~coagents.run_dir.RunStatus` of the runs marked)."""
    incomplete = incomplete or {}
    args.out.mkdir(parents=True, exist_ok=True)
    plot_steps(
        [(f"{k} [{incomplete[k].state}]" if k in incomplete else k, v) for k, v in tables.items()],
        args.out / "figure2.png",
        window=args.smooth,
        label="steps to goal",
        title="Steps to goal per episode (the paper's Figure 2)",
        notes=[f"{label}: {runs[label]} is {status}" for label, status in incomplete.items()],
    )
    for name, path, task in (
        ("original", args.original, "original task"),
        ("modified", args.modified, "modified task"),
    ):
        if path is None:
            continue
        picture = plot_primitives(path, task, args.out)
        if picture is not None:
            picture.rename(args.out / f"figure3_{name}.png")
    numbers = {label: run_numbers(path) for label, path in runs.items()}
    for label, status in incomplete.items():
        numbers[label]["incomplete"] = status.state
        numbers[label]["incomplete_detail"] = status.detail
    text = table(numbers)
    write_text_atomic(text, args.out / "results.md")
    write_text_atomic(json.dumps(numbers, indent=2) + "\n", args.out / "results.json")
    return text


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
