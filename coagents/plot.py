"""Plots across trials from run directories: ``python -m coagents.plot RUN_DIR...``.

- ``steps_to_goal.png``: steps per episode against episode, mean +- standard
  error across trials, log y (the paper's Figure 2), one curve per run;
- ``primitives_<label>.png``: the motor primitives of one trial of each run that
  has them, in the style of the paper's Figure 3.

Examples::

    python -m coagents.plot outputs/.../run_a outputs/.../run_b --labels CN "CN'" --out figs
    python -m coagents.plot multirun/.../0-seed=0 --smooth 20
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from coagents.checkpoint import load_checkpoint  # noqa: E402
from coagents.metrics import read_metrics  # noqa: E402


def save_figure(fig, out: Path) -> Path:
    """Save ``fig`` as ``out`` atomically (a temporary file renamed over it) and close it."""
    tmp = out.with_name(f".{out.name}.tmp{out.suffix}")
    try:
        fig.savefig(tmp, dpi=150)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return out


def episode_matrix(rows: list[dict], key: str = "steps") -> np.ndarray:
    """``[trials, episodes]`` of ``key``, NaN where a trial has no such episode."""
    trials = 1 + max(r["trial"] for r in rows)
    episodes = 1 + max(r["episode"] for r in rows)
    out = np.full((trials, episodes), np.nan)
    for r in rows:
        value = r.get(key)
        out[r["trial"], r["episode"]] = np.nan if value is None else value
    return out


def mean_and_sem(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode mean and standard error over trials (NaN-aware)."""
    count = np.sum(~np.isnan(matrix), axis=0)
    mean = np.nanmean(matrix, axis=0)
    std = np.zeros_like(mean)
    several = count > 1  # episodes only one trial reached have no spread
    std[several] = np.nanstd(matrix[:, several], axis=0, ddof=1)
    sem = np.where(several, std / np.sqrt(np.maximum(count, 1)), 0.0)
    return mean, sem


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` episodes (1: none)."""
    if window <= 1:
        return values
    kernel = np.ones(window) / window
    padded = np.concatenate([np.full(window - 1, values[0]), values])
    return np.convolve(padded, kernel, mode="valid")


def plot_steps(runs: list[tuple[str, list[dict]]], out: Path, window: int = 1) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, rows in runs:
        mean, sem = mean_and_sem(episode_matrix(rows))
        mean, sem = smooth(mean, window), smooth(sem, window)
        episodes = np.arange(1, len(mean) + 1)
        trials = 1 + max(r["trial"] for r in rows)
        (line,) = ax.plot(episodes, mean, label=f"{label} ({trials} trials)", lw=1.2)
        ax.fill_between(
            episodes,
            np.maximum(mean - sem, 1e-3),
            mean + sem,
            color=line.get_color(),
            alpha=0.25,
            lw=0,
        )
    ax.set_yscale("log")
    ax.set_xlabel("episode")
    ax.set_ylabel("steps to goal (mean ± s.e.)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, out)


def run_config(run_dir: Path):
    path = run_dir / ".hydra" / "config.yaml"
    return OmegaConf.load(path) if path.is_file() else None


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
    from coagents.figures import primitive_figure

    probs = primitive_probabilities(run_dir)
    if probs is None:
        return None
    cfg = run_config(run_dir)
    modified = cfg is not None and "Modified" in str(cfg.env.id)
    fig = primitive_figure(
        probs[trial].numpy(), modified=modified, title=f"{label}: motor primitives of trial {trial}"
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
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (with metrics.jsonl)")
    parser.add_argument("--labels", nargs="+", help="one label per run (default: dir names)")
    parser.add_argument("--out", type=Path, help="output directory (default: the first run)")
    parser.add_argument("--smooth", type=int, default=1, help="moving-average window (episodes)")
    parser.add_argument("--trial", type=int, default=0, help="trial whose primitives to draw")
    parser.add_argument("--no-primitives", action="store_true", help="skip primitive pictures")
    args = parser.parse_args(argv)
    labels = args.labels or [run.name for run in args.runs]
    if len(labels) != len(args.runs):
        parser.error(f"{len(args.runs)} runs but {len(labels)} labels")
    if args.smooth < 1 or not math.isfinite(args.smooth):
        parser.error("--smooth must be >= 1")
    runs = []
    for run, label in zip(args.runs, labels, strict=True):
        try:
            runs.append((label, read_metrics(run)))
        except FileNotFoundError as error:
            parser.error(str(error))
        if not runs[-1][1]:
            parser.error(f"{run}: the metrics table has no finished episode yet")
    out_dir = args.out or args.runs[0]
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [plot_steps(runs, out_dir / "steps_to_goal.png", args.smooth)]
    if not args.no_primitives:
        for run, label in zip(args.runs, labels, strict=True):
            path = plot_primitives(run, label, out_dir, args.trial)
            if path is not None:
                written.append(path)
    for path in written:
        print(path)
    return written


if __name__ == "__main__":
    main()
