"""Publication plots from run directories: ``python -m coagents.plot RUN_OR_SWEEP...``.

For every metric asked for (default: the episode length and the return) one
figure, ``<metric>.png``: the metric per episode, one curve per run with the
mean +- standard error across its trials, smoothed by a trailing moving
average (default 10 episodes, as the README's Figure 2; over the episodes so
far where fewer have been run), with a title saying what is plotted, a
y-label that follows the task and the legend outside the curves; the legend's
n is the number of trials with a value at an episode (a range, ``n = 1–3
trials``, where trials reach different lengths). Labels come from the runs'
``task.json`` (written by the trainer from the task hook; every run and every
job of a sweep): lengths are "steps to goal" only if every task has a goal
(the LIDAR room; file ``steps_to_goal.png``, log y), otherwise "episode
length" (``episode_length.png``); ``--goal`` / ``--no-goal`` override it. The
title names the env where every run has the same one.

A **multirun directory** (Hydra's ``-m`` output: job directories with
``metrics.jsonl``) is plotted as one curve per config: jobs whose overrides
differ only in ``seed`` (and in run-control keys: ``logger.*``,
``hydra/...``, ``trainer.resume``) form one config; each job is first
averaged over its trials and the curve is the mean +- standard error over the
seeds (n = the number of jobs that reached the episode). A config with a
single job falls back to the spread over its trials; the legend gives n and
what it counts. Jobs of one config must have the same saved config but for
the seed (and run control); two that differ are an error naming them.

**Only complete jobs are averaged** (:func:`coagents.run_dir.run_status`): a job
that failed, diverged, was stopped (Ctrl-C, SIGTERM, ``stop_after_episodes``)
or has not finished (still running, killed, a resume not done) is left out of
its config's curve; the legend counts them (``2 jobs excluded``) and a note
under the figure (and on stderr) names each with why. A sweep with no complete
job is an error naming it. A run directory named on the command line is drawn
whatever its state, its state in the legend (``[stopped]``) and, with why, in the note.

Censored episodes (a trial's episode in progress when it failed or hit its
step cap, ``"censored": true``) are included with the length they reached (a
lower bound); the legend says how many.

``primitives_<label>.png``: the motor primitives of one trial of each LIDAR
run with a checkpoint, in the style of the paper's Figure 3, each with its
thresholded and its expected speed, labelled.

Examples::

    python -m coagents.plot outputs/.../run_a outputs/.../run_b --labels CN "CN'" --out figs
    python -m coagents.plot multirun/2026-12-20/10-00-00-sweep --metric return --smooth 20
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import textwrap
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from coagents.checkpoint import load_checkpoint  # noqa: E402
from coagents.errors import CheckpointError, RunDirError  # noqa: E402
from coagents.metrics import METRICS_NAME, read_metrics  # noqa: E402
from coagents.run_dir import (  # noqa: E402
    ERROR_FILE,
    RESUMABLE,
    RunStatus,
    drop_keys,
    holds_run,
    read_data,
    run_status,
)

TASK_NAME = "task.json"
#: overrides that do not make a different config (run control, not the experiment)
RUN_CONTROL = ("seed", "logger.", "hydra/", "hydra.", "trainer.resume", "trainer.stop_after")


class PlotError(Exception):
    """An argument that does not fit the runs (one line for the command)."""


def save_figure(fig, out: Path) -> Path:
    """Save ``fig`` as ``out`` atomically (a temporary file renamed over it) and close it.

    A failed write names ``out``, not the temporary file.
    """
    tmp = out.with_name(f".{out.name}.tmp{out.suffix}")
    try:
        fig.savefig(tmp, dpi=150, bbox_inches="tight")
        tmp.replace(out)
    except OSError as error:
        raise OSError(error.errno, error.strerror or str(error), str(out)) from None
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return out


def episode_matrix(rows: list[dict], key: str = "steps") -> np.ndarray:
    """``[trials, episodes]`` of ``key``, NaN where a trial has no such episode.

    Censored rows count at their episode index (their value is what the
    episode reached before its trial stopped).
    """
    trials = 1 + max(r["trial"] for r in rows)
    episodes = 1 + max(r["episode"] for r in rows)
    out = np.full((trials, episodes), np.nan)
    for r in rows:
        value = r.get(key)
        out[r["trial"], r["episode"]] = np.nan if value is None else value
    return out


def mean_and_sem(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and standard error over rows (NaN-aware; 0 where one row has data)."""
    count = np.sum(~np.isnan(matrix), axis=0)
    with warnings.catch_warnings():  # columns no row reached are NaN, silently
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(matrix, axis=0)
    std = np.zeros_like(mean)
    several = count > 1  # episodes only one trial reached have no spread
    std[several] = np.nanstd(matrix[:, several], axis=0, ddof=1)
    sem = np.where(several, std / np.sqrt(np.maximum(count, 1)), 0.0)
    return mean, sem


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` episodes (1: none).

    The value at episode ``i`` is the mean of the episodes ``i - window + 1 .. i``
    that have a value (fewer at the start: the mean of those so far; NaN where
    none has one), so a run shorter than the window is averaged over what it has,
    not padded with its first episode, and one missing value does not blank
    ``window`` episodes.
    """
    values = np.asarray(values, dtype=float)
    if window <= 1 or values.size == 0:
        return values
    known = ~np.isnan(values)
    total = np.concatenate([[0.0], np.cumsum(np.where(known, values, 0.0))])
    count = np.concatenate([[0], np.cumsum(known)])
    end = np.arange(1, len(values) + 1)
    start = np.maximum(end - window, 0)
    n = count[end] - count[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (total[end] - total[start]) / np.maximum(n, 1), np.nan)


# -- runs and sweeps --------------------------------------------------------------------
class Curve:
    """One curve: a label, per-episode mean and s.e., and what the spread is over."""

    def __init__(
        self, label: str, mean, sem, n: int, unit: str, censored: int, n_min: int | None = None
    ) -> None:
        self.label, self.mean, self.sem = label, mean, sem
        self.n, self.unit, self.censored = n, unit, censored
        #: the fewest with a value at any plotted episode (``n``: at the most)
        self.n_min = n if n_min is None else n_min
        #: jobs of this config left out of it, not complete
        self.excluded = 0

    def legend(self) -> str:
        n = f"{self.n_min}–{self.n}" if self.n_min < self.n else f"{self.n}"
        text = f"{self.label} (n = {n} {self.unit}"
        if self.censored:
            text += f"; {self.censored} censored ep."
        if self.excluded:
            text += f"; {self.excluded} job{'s' * (self.excluded > 1)} excluded"
        return text + ")"


def table_rows(run: Path) -> list[dict]:
    """The rows of ``run``'s metrics table, each with a whole ``trial`` and ``episode``.

    Raises:
        RunDirError: a line is not a row of a metrics table (naming the file and line).
    """
    rows = read_metrics(run)
    for number, row in enumerate(rows, 1):
        for key in ("trial", "episode"):
            value = row.get(key)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                raise RunDirError(
                    f"{run / METRICS_NAME}, row {number}: {key} = {value!r}, not an index "
                    "from 0; the table is damaged or not a metrics table"
                )
    return rows


def is_run(path: Path) -> bool:
    return (path / METRICS_NAME).is_file()


def sweep_jobs(path: Path) -> list[Path]:
    """The job directories of a multirun directory (those with a metrics table)."""
    return sorted((p for p in path.iterdir() if p.is_dir() and is_run(p)), key=_job_order)


def all_jobs(path: Path) -> list[Path]:
    """Every job directory of a multirun directory: those holding a run or a job's error."""
    return sorted(
        (
            p
            for p in path.iterdir()
            if p.is_dir() and (holds_run(p) is not None or (p / ERROR_FILE).is_file())
        ),
        key=_job_order,
    )


def excluded_jobs(path: Path) -> list[tuple[Path, RunStatus]]:
    """The jobs of a multirun directory that are not complete, with their status."""
    out = []
    for job in all_jobs(path):
        status = run_status(job)
        if not status.complete:
            out.append((job, status))
    return out


def exclusion_notes(paths: list[Path]) -> list[str]:
    """One line per argument with a job or run that is not complete (the figure's note)."""
    notes = []
    for path in paths:
        if is_run(path):
            status = run_status(path)
            if not status.complete:
                notes.append(f"{path.name}: drawn as it is, {status}")
            continue
        excluded = excluded_jobs(path)
        if excluded:
            total = len(all_jobs(path))
            jobs = "; ".join(f"{job.name}: {status}" for job, status in excluded)
            notes.append(
                f"{path.name}: {len(excluded)} of {total} jobs not complete, excluded: {jobs}"
            )
    return notes


def _job_order(path: Path):
    head = path.name.split("-", 1)[0]
    return (int(head), path.name) if head.isdigit() else (math.inf, path.name)


def job_overrides(job: Path) -> list[str]:
    """The job's command-line overrides (``.hydra/overrides.yaml``, a YAML list; no code runs)."""
    path = job / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return [job.name]
    items = read_data(path, "yaml") or []
    if not isinstance(items, list):
        raise RunDirError(f"{path}: not a list of overrides")
    return [str(item) for item in items]


def config_key(overrides: list[str]) -> str:
    """The overrides that define the experiment (seed and run-control keys dropped)."""
    kept = []
    for item in overrides:
        key = item.lstrip("+~").split("=", 1)[0]
        if not key.startswith(RUN_CONTROL):
            kept.append(item)
    return ", ".join(sorted(kept)) or "defaults"


def _counts(matrix: np.ndarray) -> tuple[int, int]:
    """(fewest, most) rows with a value at an episode some row has a value at."""
    count = np.sum(~np.isnan(matrix), axis=0)
    count = count[count > 0]
    return (int(count.min()), int(count.max())) if count.size else (0, 0)


def run_curve(label: str, rows: list[dict], key: str) -> Curve:
    matrix = episode_matrix(rows, key)
    mean, sem = mean_and_sem(matrix)
    censored = sum(bool(r.get("censored")) for r in rows)
    low, high = _counts(matrix)
    return Curve(label, mean, sem, high, "trials", censored, low)


def sweep_curves(path: Path, key: str, label: str | None = None) -> list[Curve]:
    """One curve per config of a multirun directory: mean +- s.e. over its complete seeds.

    Raises:
        PlotError: no job is complete, or two jobs of one config differ in their saved
            config beyond the seed.
    """
    groups: dict[str, list[Path]] = {}
    left_out: dict[str, int] = {}
    excluded = dict(excluded_jobs(path))
    for job in all_jobs(path):
        name = config_key(job_overrides(job))
        if job in excluded:
            left_out[name] = left_out.get(name, 0) + 1
        else:
            groups.setdefault(name, []).append(job)
    if not groups:
        why = "; ".join(f"{job.name}: {status}" for job, status in excluded.items())
        raise PlotError(
            f"{path}: none of its {len(excluded)} jobs is complete, nothing to plot ({why}); "
            "plot a job's directory itself to see it as it is"
        )
    curves = []
    for name, jobs in groups.items():
        _same_config(path, name, jobs)
        tables = [table_rows(job) for job in jobs]
        text = name if label is None else (label if len(groups) == 1 else f"{label}: {name}")
        censored = sum(bool(r.get("censored")) for rows in tables for r in rows)
        if len(tables) == 1:
            curve = run_curve(text, tables[0], key)
            curve.label = f"{text} (one seed)"
            curve.excluded = left_out.get(name, 0)
            curves.append(curve)
            continue
        per_seed = [mean_and_sem(episode_matrix(rows, key))[0] for rows in tables]
        width = max(len(m) for m in per_seed)
        stacked = np.full((len(per_seed), width), np.nan)
        for i, m in enumerate(per_seed):
            stacked[i, : len(m)] = m
        mean, sem = mean_and_sem(stacked)
        low, high = _counts(stacked)
        curve = Curve(text, mean, sem, high, "seeds", censored, low)
        curve.excluded = left_out.get(name, 0)
        curves.append(curve)
    return curves


#: saved-config keys that do not make a different experiment
RUN_CONTROL_KEYS = ("seed", "logger", *RESUMABLE)


def _fingerprint(job: Path) -> tuple[str, dict] | None:
    """The job's saved config less its seed and run control, as text and as a tree
    (``None``: the job has no saved config)."""
    cfg = run_config(job)
    if cfg is None:
        return None
    data = OmegaConf.to_container(cfg, resolve=False)
    drop_keys(data, RUN_CONTROL_KEYS)
    return json.dumps(data, sort_keys=True, default=str), data


def _same_config(path: Path, name: str, jobs: list[Path]) -> None:
    """Refuse to average jobs whose saved configs differ beyond the seed."""
    seen: tuple[Path, str, dict] | None = None
    for job in jobs:
        found = _fingerprint(job)
        if found is None:
            continue
        if seen is None:
            seen = (job, *found)
        elif found[0] != seen[1]:
            key = _first_difference(seen[2], found[1])
            raise PlotError(
                f"{path}: jobs {seen[0].name} and {job.name} have the same overrides "
                f"({name}) but their saved configs differ in {key}, so they are not seeds of "
                "one config; plot them as separate run directories"
            )


def _first_difference(a: object, b: object, prefix: str = "") -> str:
    """The first dotted key where two config trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b), key=str):
            if a.get(key) != b.get(key):
                return _first_difference(a.get(key), b.get(key), f"{prefix}{key}.")
    return prefix.rstrip(".") or "(the whole config)"


def curves_for(paths: list[Path], labels: list[str] | None, key: str) -> list[Curve]:
    """The curves of every argument: a run as it is (its state marked unless complete),
    a multirun directory's configs over their complete jobs.

    Raises:
        PlotError: a run's table has no row yet, or :func:`sweep_curves` refuses a sweep.
    """
    out = []
    for index, path in enumerate(paths):
        label = (labels[index] if labels else None) or path.name
        if is_run(path):
            rows = table_rows(path)
            if not rows:
                raise PlotError(f"{path / METRICS_NAME} has no finished episode yet")
            status = run_status(path)
            if not status.complete:
                label = f"{label} [{status.state}]"
            out.append(run_curve(label, rows, key))
        else:
            out.extend(sweep_curves(path, key, labels[index] if labels else None))
    return out


# -- labels from the task ------------------------------------------------------------------
def task_description(path: Path) -> dict | None:
    """The ``task.json`` of a run (or of the first job of a sweep that has one), if any."""
    tasks = task_descriptions(path)
    return tasks[0] if tasks else None


def task_descriptions(path: Path) -> list[dict]:
    """The ``task.json`` of a run, or of every job of a sweep that has one."""
    out = []
    for run in [path] if is_run(path) else sweep_jobs(path):
        file = run / TASK_NAME
        if file.is_file():
            task = read_data(file, "json")
            if not isinstance(task, dict):
                raise RunDirError(f"{file}: not a task description (a JSON object)")
            out.append(task)
    return out


def env_id(path: Path) -> str | None:
    """The env id in the run's (or first job's) saved config, read as YAML only."""
    ids = env_ids(path)
    return ids[0] if ids else None


def env_ids(path: Path) -> list[str]:
    """The env id of a run, or of every job of a sweep, from the saved config (YAML only)."""
    out = []
    for run in [path] if is_run(path) else sweep_jobs(path):
        cfg = run_config(run)
        if cfg is not None:
            value = OmegaConf.select(cfg, "env.id", default=None, throw_on_missing=False)
            if value is not None:
                out.append(str(value))
    return out


def common_task(paths: list[Path]) -> dict | None:
    """The task of the runs for their labels: lengths are "steps to goal" only if every
    run (every job of a sweep) has a goal; other labels from the first that has one."""
    tasks = [t for path in paths for t in task_descriptions(path)]
    if not tasks:
        return None
    labels: dict[str, str] = {}
    for task in reversed(tasks):
        labels.update(task.get("labels", {}))
    return {**tasks[0], "goal": all(t.get("goal") for t in tasks), "labels": labels}


def metric_label(key: str, task: dict | None, goal: bool | None) -> str:
    if key == "steps":
        if goal is None:
            goal = bool(task and task.get("goal"))
        return "steps to goal" if goal else "episode length"
    if key == "return":  # (metrics.py: the sum of the rewards of the episode)
        return "undiscounted return"
    labels = (task or {}).get("labels", {})
    if key not in labels and key.startswith("td_abs/"):  # (metrics.py: the learning signals)
        return f"mean |TD error| of {key.split('/', 1)[1]}"
    return labels.get(key, key.replace("_", " "))


def file_name(key: str, label: str) -> str:
    """``steps_to_goal`` / ``episode_length`` for lengths, else the column's name."""
    if key == "steps":
        return "steps_to_goal" if label == "steps to goal" else "episode_length"
    return _slug(key)


def plot_metric(
    curves: list[Curve],
    out: Path,
    label: str,
    window: int = 10,
    title: str | None = None,
    log: bool | None = None,
    notes: list[str] = (),
) -> Path:
    """Save :func:`metric_figure` as ``out``."""
    return save_figure(metric_figure(curves, label, window, title, log, notes), out)


def metric_figure(
    curves: list[Curve],
    label: str,
    window: int = 10,
    title: str | None = None,
    log: bool | None = None,
    notes: list[str] = (),
):
    """One figure of ``curves`` (mean +- s.e.), smoothed over ``window`` episodes; log y
    for steps to goal (unless ``log`` says otherwise), the legend right of the axes;
    ``notes`` (the jobs left out: :func:`exclusion_notes`) under the axes."""
    if log is None:
        log = label == "steps to goal"
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    units = sorted({c.unit for c in curves})
    for curve in curves:
        mean, sem = smooth(curve.mean, window), smooth(curve.sem, window)
        episodes = np.arange(1, len(mean) + 1)
        # a marker where a point has no neighbour to draw a line to (a one-episode run,
        # an episode between missing values): a line alone would leave it invisible
        known = np.concatenate([[False], ~np.isnan(mean), [False]])
        alone = known[1:-1] & ~known[:-2] & ~known[2:]
        (line,) = ax.plot(episodes, mean, label=curve.legend(), lw=1.2)
        if alone.any():
            ax.plot(episodes[alone], mean[alone], "o", ms=4, color=line.get_color())
        low = np.maximum(mean - sem, 1e-3) if log else mean - sem
        ax.fill_between(episodes, low, mean + sem, color=line.get_color(), alpha=0.25, lw=0)
        if alone.any():
            ax.errorbar(
                episodes[alone],
                mean[alone],
                yerr=[(mean - low)[alone], sem[alone]],
                fmt="none",
                ecolor=line.get_color(),
                alpha=0.5,
            )
    if log:
        ax.set_yscale("log")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))  # whole episodes
    ax.set_xlabel("episode")
    ax.set_ylabel(f"{label} (mean ± s.e.)")
    ax.grid(True, which="both", alpha=0.3)
    spread = " and ".join(units)
    smoothing = f"{window}-episode moving average" if window > 1 else "no smoothing"
    ax.set_title(title or f"{label[0].upper()}{label[1:]} per episode", fontsize=11)
    fig.text(0.01, -0.02, f"shaded: ± one standard error over {spread}; {smoothing}", fontsize=8)
    if notes:
        wrapped = (textwrap.wrap(note, 130, subsequent_indent="  ") for note in notes)
        lines = [line for note in wrapped for line in note]
        fig.text(0.01, -0.04, "\n".join(lines), fontsize=7, va="top")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def plot_steps(
    runs: list[tuple[str, list[dict]]],
    out: Path,
    window: int = 10,
    label: str = "steps to goal",
    title: str | None = None,
    notes: list[str] = (),
) -> Path:
    """Steps per episode of several runs (``(label, rows)``), mean +- s.e. across trials."""
    curves = [run_curve(name, rows, "steps") for name, rows in runs]
    return plot_metric(curves, out, label, window, title, notes=notes)


# -- primitives ------------------------------------------------------------------------
def run_config(run_dir: Path):
    path = run_dir / ".hydra" / "config.yaml"
    return read_data(path, "omegaconf") if path.is_file() else None


def primitive_probabilities(run_dir: Path, node: str = "primitives") -> torch.Tensor | None:
    """``[B, P, 50]`` firing probabilities from the run's checkpoint (``None``: no primitives)."""
    try:
        state = load_checkpoint(run_dir)["learner"]
    except FileNotFoundError:
        return None
    weight = state.get(f"nodes.{node}.weight")
    if weight is None:
        return None
    cfg = run_config(run_dir)
    n_primitives = 10
    if cfg is not None:
        shape = OmegaConf.select(cfg, f"network.nodes.{node}.module.n_units")
        if shape is not None and not isinstance(shape, int):
            n_primitives = int(shape[0])
    return torch.sigmoid(weight[..., 0]).view(weight.shape[0], n_primitives, -1)


def plot_primitives(run_dir: Path, label: str, out_dir: Path, trial: int = 0) -> Path | None:
    """The LIDAR primitives of one trial, thresholded and expected speeds labelled."""
    from envs.batched_room import BatchedLidarRoom
    from envs.figures import primitive_figure
    from envs.task import expected_primitive_speeds

    task = task_description(run_dir)
    if task is not None and task.get("task") != "lidar_room":
        return None
    probs = primitive_probabilities(run_dir)
    if probs is None or probs.shape[-1] != 50:
        return None
    if not 0 <= trial < probs.shape[0]:
        raise PlotError(f"--trial {trial}: {run_dir} has trials 0..{probs.shape[0] - 1}")
    cfg = run_config(run_dir)
    modified = cfg is not None and "Modified" in str(cfg.env.id)
    room = BatchedLidarRoom(1, modified=modified)
    expected = expected_primitive_speeds(room.action_velocity, probs[trial]).numpy()
    fig = primitive_figure(
        probs[trial].numpy(),
        modified=modified,
        expected=expected,
        title=f"{label}: motor primitives of trial {trial}",
    )
    out = out_dir / f"primitives_{_slug(label)}.png"
    return save_figure(fig, out)


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label).strip("_") or "run"


def main(argv: list[str] | None = None) -> list[Path]:
    parser = argparse.ArgumentParser(
        prog="python -m coagents.plot",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "runs", nargs="+", type=Path, help="run directories or multirun directories"
    )
    parser.add_argument("--labels", nargs="+", help="one label per argument (default: names)")
    parser.add_argument("--out", type=Path, help="output directory (default: the first argument)")
    parser.add_argument(
        "--smooth", type=int, default=10, help="moving-average window in episodes (1: none)"
    )
    parser.add_argument(
        "--metric",
        nargs="+",
        default=["steps", "return"],
        help="columns to plot (default: steps return; any metrics.jsonl column)",
    )
    goal = parser.add_mutually_exclusive_group()
    goal.add_argument(
        "--goal", dest="goal", action="store_true", default=None, help="lengths: 'steps to goal'"
    )
    goal.add_argument("--no-goal", dest="goal", action="store_false", help="'episode length'")
    parser.add_argument("--title", help="the figure title (default: what is plotted)")
    parser.add_argument("--trial", type=int, default=0, help="trial whose primitives to draw")
    parser.add_argument("--no-primitives", action="store_true", help="skip primitive pictures")
    args = parser.parse_args(argv)
    labels = args.labels
    if labels and len(labels) != len(args.runs):
        parser.error(f"{len(args.runs)} runs but {len(labels)} labels")
    if args.smooth < 1:
        parser.error("--smooth must be >= 1")
    for run in args.runs:
        if not run.is_dir():
            parser.error(f"{run}: not a directory")
        if not is_run(run) and not all_jobs(run):
            parser.error(f"{run}: no metrics.jsonl here nor in any job directory below it")
    out_dir = args.out or args.runs[0]
    try:
        written = _plot(args, parser, out_dir)
    # --trial out of range, a damaged checkpoint or metrics table
    except (PlotError, CheckpointError, RunDirError) as error:
        print(f"[plot] {' '.join(str(error).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as error:  # a read-only or full disk
        where = error.filename or out_dir
        print(
            f"[plot] cannot write {where}: {error.strerror or error} (choose a writable "
            "directory with --out)",
            file=sys.stderr,
        )
        raise SystemExit(4) from None
    for path in written:
        print(path)
    return written


def _plot(args, parser, out_dir: Path) -> list[Path]:
    """The figures of :func:`main`, written into ``out_dir``."""
    labels = args.labels
    task = common_task(args.runs)
    envs = {e for run in args.runs for e in env_ids(run)}
    by_metric = {}  # (every --metric checked before the first figure is written)
    for key in args.metric:
        curves = curves_for(args.runs, labels, key)
        if all(np.isnan(c.mean).all() for c in curves):
            parser.error(f"--metric {key}: no run has values in that column")
        by_metric[key] = curves
    notes = exclusion_notes(args.runs)
    for note in notes:
        print(f"[plot] {note}", file=sys.stderr)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for key, curves in by_metric.items():
        label = metric_label(key, task, args.goal)
        title = args.title
        if title is None:
            title = f"{label[0].upper()}{label[1:]} per episode"
            if len(envs) == 1:
                title += f", {next(iter(envs))}"
        out = out_dir / f"{file_name(key, label)}.png"
        written.append(plot_metric(curves, out, label, args.smooth, title, notes=notes))
    if not args.no_primitives:
        for index, run in enumerate(args.runs):
            if not is_run(run):
                continue
            path = plot_primitives(run, labels[index] if labels else run.name, out_dir, args.trial)
            if path is not None:
                written.append(path)
    return written


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
