"""Pick the best parameters from a finished sweep: ``python -m coagents.baselines.sweep DIR``.

    python -m coagents.baselines.sweep multirun/2026-01-01/10-00-00-ks_grid
    python -m coagents.baselines.sweep DIR --last 200 --rank steps --top 20
    python -m coagents.baselines.sweep DIR --out ranking     # ranking.csv, ranking.json

Every job directory under ``DIR`` (one holding ``.hydra/overrides.yaml``, as
``train.py -m`` writes them, locally or through SLURM) is read:

- its parameters: the job's overrides (``baseline.t=10`` ...);
- ``metrics.jsonl``: for every trial, the mean steps per episode over its last
  ``--last`` episodes (0: all of them); the job's score is the mean of these
  over its trials that did not fail, with the standard error across trials;
- ``summary.json``: which trials failed (the paper's rule, a trial that
  finishes no episode in ``trainer.failure_steps`` steps), were step-capped;
- the job's status, by the rule every tool that aggregates runs applies
  (:func:`coagents.run_dir.run_status`): ``done`` (complete), ``incomplete``
  (stopped, still running, killed, a resume not finished) or ``error`` (a
  config error, a crash or a divergence).

Ranking (``--rank``), best first; finished jobs before unfinished ones, jobs
with errors last. The ``best:`` line names the best *finished* job; where none
has finished it says so (the table still ranks the others by their episodes
so far, marked):

- ``failures`` (default): the lower failure rate first, then fewer steps: a
  setting that loses trials is worse than one that does not;
- ``steps``: fewer steps over the trials that did not fail, whatever the
  failure rate (how the paper plots NAC, which failed 1/3 of its trials);
- ``penalized``: every failed trial counts as ``trainer.failure_steps`` steps
  per episode in the mean.

It prints a table and writes ``sweep_ranking.csv`` and ``sweep_ranking.json``
in ``DIR`` (or ``--out PREFIX``.csv/.json), one row per job with every column.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
from pathlib import Path

from coagents.metrics import read_metrics
from coagents.run_dir import COMPLETE, DIVERGED, FAILED, STOPPED, UNFINISHED, run_status

RANKS = ("failures", "steps", "penalized")
STATUS_ORDER = {"done": 0, "incomplete": 1, "error": 2}
#: a job's status in the ranking, from :func:`coagents.run_dir.run_status`'s state
STATUS_OF_RUN = {
    COMPLETE: "done",
    STOPPED: "incomplete",
    UNFINISHED: "incomplete",
    DIVERGED: "error",
    FAILED: "error",
}


def find_jobs(root: Path) -> list[Path]:
    """Job directories under ``root`` (each has ``.hydra/overrides.yaml``), in job order."""
    jobs = sorted({p.parent.parent for p in root.rglob(".hydra/overrides.yaml")})

    def key(path: Path):
        head = path.name.split("-", 1)[0]
        return (0, int(head), str(path)) if head.isdigit() else (1, 0, str(path))

    return sorted(jobs, key=key)


def read_overrides(job: Path) -> dict[str, str]:
    """The job's ``key=value`` overrides (``+``/``~`` prefixes and Hydra's escapes dropped)."""
    out = {}
    path = job / ".hydra" / "overrides.yaml"
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line.startswith("- "):
            continue
        item = line[2:].strip().strip("'\"")
        key, sep, value = item.partition("=")
        if sep:
            out[key.lstrip("+~")] = re.sub(r"\\(.)", r"\1", value)  # Hydra's escapes: fourier\:1
    return out


def _failure_steps(job: Path) -> float:
    path = job / ".hydra" / "config.yaml"
    if path.is_file():
        from omegaconf import OmegaConf

        value = OmegaConf.select(OmegaConf.load(path), "trainer.failure_steps")
        if value is not None:
            return float(value)
    return 1e6


def summarise_job(job: Path, last: int) -> dict:
    """One row of the ranking for the job in ``job``."""
    row: dict = {"job": job.name, "path": str(job), "params": read_overrides(job)}
    summary_path = job / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
    try:
        rows = read_metrics(job)
    except FileNotFoundError:
        rows = []
    if summary is not None:
        trials = int(summary["trials"])
        failed = set(summary.get("failed_trials", []))
        capped = set(summary.get("step_capped_trials", []))
    else:
        trials = 1 + max((r["trial"] for r in rows), default=-1)
        failed, capped = set(), set()
    run = run_status(job)
    status = STATUS_OF_RUN[run.state]
    if status == "error":
        row["error"] = run.detail[:200]
    per_trial: dict[int, list[int]] = {t: [] for t in range(trials)}
    for r in rows:
        per_trial.setdefault(r["trial"], []).append(r["steps"])
    means = {}
    for t, steps in per_trial.items():
        recent = steps[-last:] if last > 0 else steps
        if recent:
            means[t] = sum(recent) / len(recent)
    ok = [means[t] for t in sorted(means) if t not in failed]
    n_trials = max(trials, len(per_trial))
    row.update(
        status=status,
        trials=n_trials,
        failed=len(failed),
        failure_rate=len(failed) / n_trials if n_trials else math.nan,
        step_capped=len(capped),
        episodes_min=min((len(v) for v in per_trial.values()), default=0),
        episodes_mean=(
            sum(len(v) for v in per_trial.values()) / len(per_trial) if per_trial else 0.0
        ),
        mean_steps=_mean(ok),
        sem_steps=_sem(ok),
        trials_scored=len(ok),
    )
    penalty = _failure_steps(job)
    penalized = ok + [penalty] * len(failed)
    row["penalized_steps"] = _mean(penalized)
    return row


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.inf


def _sem(values: list[float]) -> float:
    n = len(values)
    if n < 2:
        return math.nan
    mean = sum(values) / n
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1) / n)


def rank_jobs(rows: list[dict], rank: str = "failures") -> list[dict]:
    """``rows`` sorted best first by ``rank``; adds ``rank`` (1-based) to each."""
    if rank not in RANKS:
        raise ValueError(f"rank must be one of {RANKS}, got {rank!r}")

    def key(row):
        status = STATUS_ORDER.get(row["status"], 3)
        if rank == "failures":
            return (status, row["failure_rate"], row["mean_steps"])
        if rank == "steps":
            return (status, row["mean_steps"], row["failure_rate"])
        return (status, row["penalized_steps"], row["failure_rate"])

    ordered = sorted(rows, key=key)
    for i, row in enumerate(ordered, 1):
        row["rank"] = i
    return ordered


def swept_keys(rows: list[dict]) -> list[str]:
    """The override keys whose values differ between jobs (all keys if only one job)."""
    keys: list[str] = []
    for row in rows:
        for k in row["params"]:
            if k not in keys:
                keys.append(k)
    if len(rows) < 2:
        return keys
    return [k for k in keys if len({row["params"].get(k) for row in rows}) > 1]


def write_outputs(rows: list[dict], prefix: Path, meta: dict) -> tuple[Path, Path]:
    keys = swept_keys(rows)
    columns = [
        "rank", "job", "status", *keys, "trials", "failed", "failure_rate", "step_capped",
        "episodes_min", "episodes_mean", "trials_scored", "mean_steps", "sem_steps",
        "penalized_steps", "path",
    ]  # fmt: skip
    csv_path, json_path = prefix.with_suffix(".csv"), prefix.with_suffix(".json")
    with open(csv_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, **{k: row["params"].get(k, "") for k in keys}})
    payload = {**meta, "swept": keys, "jobs": [_json_safe(r) for r in rows]}
    json_path.write_text(json.dumps(payload, indent=2) + "\n")
    return csv_path, json_path


def _json_safe(row: dict) -> dict:
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
    }


def format_table(rows: list[dict], top: int | None = None) -> str:
    keys = swept_keys(rows)
    shown = rows if top is None else rows[:top]
    header = ["rank", "job", *keys, "fail", "episodes", "steps (last)", "status"]
    lines = []
    for row in shown:
        steps = row["mean_steps"]
        text = "-" if not math.isfinite(steps) else f"{steps:.1f}"
        if math.isfinite(row["sem_steps"]):
            text += f" ± {row['sem_steps']:.1f}"
        lines.append(
            [
                str(row["rank"]),
                row["job"].split("-", 1)[0],
                *[row["params"].get(k, "") for k in keys],
                f"{row['failed']}/{row['trials']} ({row['failure_rate']:.0%})",
                f"{row['episodes_min']}",
                text,
                row["status"],
            ]
        )
    widths = [max(len(h), *(len(line[i]) for line in lines)) for i, h in enumerate(header)]
    out = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    out.append("  ".join("-" * w for w in widths))
    out += ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)) for line in lines]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(
        description="Rank the jobs of a finished sweep (python train.py -m ...) by steps to goal."
    )
    parser.add_argument("sweep_dir", type=Path, help="the multirun directory of the sweep")
    parser.add_argument(
        "--last", type=int, default=100, help="episodes per trial at the end to average (0: all)"
    )
    parser.add_argument("--rank", choices=RANKS, default="failures")
    parser.add_argument("--top", type=int, default=None, help="print only the best N rows")
    parser.add_argument(
        "--out", type=Path, default=None, help="output prefix (default: DIR/sweep_ranking)"
    )
    args = parser.parse_args(argv)
    if args.last < 0:
        parser.error("--last must be >= 0")
    if not args.sweep_dir.is_dir():
        parser.error(f"no such directory: {args.sweep_dir}")
    jobs = find_jobs(args.sweep_dir)
    if not jobs:
        parser.error(f"no job directories (with .hydra/overrides.yaml) under {args.sweep_dir}")
    rows = rank_jobs([summarise_job(job, args.last) for job in jobs], args.rank)
    prefix = args.out if args.out is not None else args.sweep_dir / "sweep_ranking"
    meta = {"sweep_dir": str(args.sweep_dir), "last": args.last, "rank": args.rank}
    csv_path, json_path = write_outputs(rows, prefix, meta)
    last = f"last {args.last} episodes" if args.last else "all episodes"
    print(
        f"{len(rows)} jobs in {args.sweep_dir}; mean steps per episode over each trial's {last} "
        f"(failed trials excluded), ranked by {args.rank}"
    )
    print(format_table(rows, args.top))
    best = rows[0]
    if best["status"] == "done":
        params = " ".join(f"{k}={v}" for k, v in best["params"].items())
        print(f"best: job {best['job'].split('-', 1)[0]}: {params}")
    else:  # (finished jobs rank first: none has finished)
        counts = ", ".join(
            f"{sum(r['status'] == s for r in rows)} {s}" for s in ("incomplete", "error")
        )
        print(f"best: none, no job has finished ({counts}); resume or rerun them first")
    print(f"wrote {csv_path} and {json_path}")
    return rows


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
