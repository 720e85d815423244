"""How sensitive the paper network's result is to its tuned parameters.

    python -m coagents.sensitivity runs/sensitivity [MORE_DIRS ...] \\
        [--untuned runs/sensitivity/untuned] --out docs/results/sensitivity

Reads every job of the given Hydra multirun (or run) directories (each job: a
directory with ``.hydra/config.yaml``, ``metrics.jsonl`` and ``summary.json``;
a job that failed before it finished may have only ``error.txt``) and writes,
into ``--out``:

- ``sensitivity_original.png`` / ``sensitivity_modified.png``: for each task,
  the final steps to goal (over the straight-line steps, log y) and the final
  average movement speed against the parameter's multiplier (log x), one line
  per parameter, the paper's targets drawn, and the untuned starting point as
  a dotted line where ``--untuned`` is given;
- ``sensitivity.md``: how many settings of each parameter still meet each
  target, and every setting's figures;
- ``sensitivity.json``: the same numbers.

**Which parameter a job varies.** The sweeps are one-at-a-time: every job of a
task differs from the reference configuration in one parameter. The
reference of a task is its most common configuration: for every leaf of the
resolved ``network.nodes`` and ``env.kwargs``, the value most jobs have; the
job with every leaf at that value is the reference point (multiplier 1). A
job's parameter is the set of leaves where it differs from the reference:

- one leaf: its value is multiplied (``agent alpha``), except for a discount
  or trace parameter (a leaf named ``gamma`` or ``lam``), where ``x 2`` of 0.97
  is meaningless: there the multiplier acts on the horizon ``1 - value``
  (``gamma = 1 - m (1 - 0.97)``), and where the reference is 1 (the shaping's
  ``gamma = 1``) there is no multiplier: the setting is in the table, not in
  the figure;
- the ``low`` and ``high`` of one distribution: a range, both ends multiplied;
  the multiplier is that of the geometric mean ``sqrt(low high)``;
- the same discount or trace leaf in several nodes (the learners' common
  ``gamma``): one parameter, multiplied on ``1 - value``, which must agree
  across the nodes.

Anything else (two unrelated leaves) is an error naming the job.

**Figures of a setting** (as :mod:`coagents.report`, over the last
``--last`` = 100 episodes of each trial): the average movement speed
(the step-weighted mean of each trial's commanded ``speed``, then the mean
over trials; the table also gives the speed moved, ``moved_speed``, where the
runs recorded it)
and the steps to goal (each trial's mean episode length, then the mean over
trials) over the mean straight-line steps. The episode a trial had in progress
when it hit its step cap or failed is counted as a censored episode (its
length so far, a lower bound): from the table's ``"censored": true`` row where
the trainer writes one, else rebuilt from ``summary.json`` and the caps (its
length is ``trial_step_cap`` minus the trial's finished steps, or
``failure_steps``); a rebuilt one has no speed or straight-line steps, and
counts only in the steps to goal.

**Targets** (the paper's, judged per setting on the mean over its trials):
speed at least 2.91 (original task) / 3.03 (modified), and steps to goal at
most 2.5 times the straight-line steps. A setting meets a target only if every
one of its trials finished all its episodes: a trial stopped by its step cap
or the failure rule, or a job that diverged, fails both targets whatever its
figures.

**Jobs without a result** (:func:`coagents.run_dir.run_status`): a job that
failed otherwise (a config error, a crash, a full disk: ``error.txt`` not
saying "diverged"), was stopped (Ctrl-C, SIGTERM, ``stop_after_episodes``) or
has not finished (still running, killed) says nothing of its setting: it is
not counted, not drawn, and listed under the tables with why (and in
``sensitivity.json`` as ``"excluded"``). No job with a result is an error, as
is a ``--reference`` run without one.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from coagents.checkpoint import write_text_atomic  # noqa: E402
from coagents.metrics import read_metrics  # noqa: E402
from coagents.report import PAPER_SPEED  # noqa: E402
from coagents.run_dir import DIVERGED, read_data, run_status  # noqa: E402

#: the paper's steps-to-goal target: within this factor of the straight-line steps
RATIO_TARGET = 2.5
#: env ids of the two tasks
TASKS = {"LidarRoom-v0": "original", "LidarRoomModified-v0": "modified"}
#: leaves whose multiplier acts on 1 - value (discounts and trace decays)
HORIZON_LEAVES = ("gamma", "lam")
#: the caps whose hit stops a trial (summary.json status)
STOPPED = ("step_cap", "failed")


# -- reading jobs ---------------------------------------------------------------------------


@dataclass
class Job:
    """One run directory: its task, its configuration leaves and its per-trial figures."""

    path: str
    task: str
    leaves: dict[str, float | int | str | bool | None]
    trials: int = 0
    episodes: int = 0
    complete_trials: int = 0
    stopped_trials: int = 0
    censored: int = 0
    error: str | None = None
    speed: float | None = None
    speed_sem: float | None = None
    steps: float | None = None
    steps_sem: float | None = None
    straight: float | None = None
    ratio: float | None = None
    moved_speed: float | None = None

    @property
    def complete(self) -> bool:
        """Every trial finished all its episodes (nothing capped, failed or lost)."""
        return self.error is None and self.trials > 0 and self.complete_trials == self.trials

    def meets_speed(self) -> bool:
        return self.complete and self.speed is not None and self.speed >= PAPER_SPEED[self.task]

    def meets_steps(self) -> bool:
        return self.complete and self.ratio is not None and self.ratio <= RATIO_TARGET


def find_jobs(root: Path) -> list[Path]:
    """Run directories under ``root`` (itself, or its subdirectories at any depth)."""
    if (root / ".hydra" / "config.yaml").is_file():
        return [root]
    return sorted(p.parent.parent for p in root.glob("**/.hydra/config.yaml"))


def config_leaves(cfg) -> dict[str, object]:
    """Flat ``{dotted key: value}`` of the resolved ``network.nodes`` and ``env.kwargs``."""
    out: dict[str, object] = {}

    def walk(node, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}.{key}")
        elif isinstance(node, list):
            out[prefix] = json.dumps(node)
        else:
            out[prefix] = node

    for section in ("network.nodes", "env.kwargs"):
        node = OmegaConf.select(cfg, section)
        if node is not None:
            walk(OmegaConf.to_container(node, resolve=True), section)
    return out


def _mean_sem(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    a = np.asarray(values, dtype=float)
    sem = float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else 0.0
    return float(a.mean()), sem


def read_job(path: Path, last: int = 100) -> Job:
    """A job's figures over each trial's last ``last`` episodes (see the module docstring)."""
    cfg = read_data(path / ".hydra" / "config.yaml", "omegaconf")
    env_id = OmegaConf.select(cfg, "env.id")
    if env_id not in TASKS:
        raise ValueError(f"{path}: env.id {env_id!r} is not one of the paper's tasks {list(TASKS)}")
    try:
        leaves = config_leaves(cfg)
    except Exception as error:  # an interpolation that cannot be resolved outside Hydra
        raise ValueError(
            f"{path}/.hydra/config.yaml: cannot resolve network.nodes: {error}"
        ) from None
    job = Job(str(path), TASKS[env_id], leaves)
    if (path / "error.txt").is_file():
        job.error = (path / "error.txt").read_text().strip()
        return job
    if not (path / "summary.json").is_file() or not (path / "metrics.jsonl").is_file():
        job.error = "no summary.json or metrics.jsonl (the job did not finish)"
        return job
    run = run_status(path)
    if run.state == DIVERGED:  # a single run the guard stopped (no error.txt)
        job.error = run.detail
        return job
    summary = read_data(path / "summary.json")
    status = list(summary["status"])
    job.trials, job.episodes = len(status), int(summary["episodes"])
    job.complete_trials = sum(s == "done" for s in status)
    job.stopped_trials = sum(s in STOPPED for s in status)
    rows = read_metrics(path)
    rows += rebuilt_censored_rows(rows, status, cfg)
    job.censored = sum(bool(r.get("censored")) for r in rows)
    speeds, moved, steps, straight = [], [], [], []
    for trial in range(job.trials):
        tail = sorted((r for r in rows if r["trial"] == trial), key=lambda r: r["episode"])
        tail = tail[-last:]
        if not tail:
            continue
        steps.append(float(np.mean([r["steps"] for r in tail])))
        straight += [r["straight_steps"] for r in tail if r.get("straight_steps") is not None]
        for key, into in (("speed", speeds), ("moved_speed", moved)):
            timed = [r for r in tail if r.get(key) is not None]
            if timed:
                into.append(
                    sum(r[key] * r["steps"] for r in timed) / sum(r["steps"] for r in timed)
                )
    job.speed, job.speed_sem = _mean_sem(speeds)
    job.moved_speed, _ = _mean_sem(moved)
    job.steps, job.steps_sem = _mean_sem(steps)
    if straight and job.steps is not None:
        job.straight = float(np.mean(straight))
        job.ratio = job.steps / job.straight
    return job


def rebuilt_censored_rows(rows: list[dict], status: list[str], cfg) -> list[dict]:
    """The in-progress episode of each stopped trial that has no censored row (steps only)."""
    out = []
    cap = OmegaConf.select(cfg, "trainer.trial_step_cap")
    failure = OmegaConf.select(cfg, "trainer.failure_steps")
    for trial, state in enumerate(status):
        mine = [r for r in rows if r["trial"] == trial]
        if state not in STOPPED or any(r.get("censored") for r in mine):
            continue
        if state == "failed" and failure is not None:
            length = int(failure)
        elif state == "step_cap" and cap is not None:
            length = int(cap) - sum(r["steps"] for r in mine)
        else:
            continue
        if length > 0:
            episode = 1 + max((r["episode"] for r in mine), default=-1)
            out.append({"trial": trial, "episode": episode, "steps": length, "censored": True})
    return out


# -- which parameter, which multiplier --------------------------------------------------------


@dataclass
class Setting:
    """One job placed on its parameter's axis."""

    task: str
    parameter: str
    value: str
    multiplier: float | None
    job: Job
    note: str = ""
    extra: dict = field(default_factory=dict)


def reference_leaves(jobs: list[Job]) -> dict[str, object]:
    """Each leaf's most common value over ``jobs`` (one-at-a-time sweeps: the reference).

    Raises ``ValueError`` naming the leaf where two values are equally common.
    """
    keys = sorted({k for j in jobs for k in j.leaves})
    out = {}
    for key in keys:
        counts = Counter(json.dumps(j.leaves.get(key)) for j in jobs).most_common(2)
        if len(counts) > 1 and counts[0][1] == counts[1][1]:
            task = jobs[0].task
            raise ValueError(
                f"cannot tell the reference value of {key} on the {task} task: "
                f"{counts[0][0]} and {counts[1][0]} are equally common; pass --reference"
            )
        out[key] = json.loads(counts[0][0])
    return out


def _short(key: str) -> str:
    """``network.nodes.agent.module.alpha`` -> ``agent alpha``; env keys -> ``shaping gamma``."""
    parts = key.split(".")
    if parts[:2] == ["env", "kwargs"]:
        return ("shaping " if parts[-1] == "gamma" else "env ") + ".".join(parts[2:])
    if parts[:2] == ["network", "nodes"] and len(parts) >= 5 and parts[3] == "module":
        return f"{parts[2]} {'.'.join(parts[4:])}"
    return key


def _horizon(value: float, ref: float) -> float | None:
    return None if ref == 1 else (1 - value) / (1 - ref)


def place(job: Job, ref: dict[str, object]) -> Setting:
    """The parameter ``job`` varies against ``ref``, its value and its multiplier."""
    diff = sorted(k for k in set(ref) | set(job.leaves) if job.leaves.get(k) != ref.get(k))
    if not diff:
        return Setting(job.task, "reference", "-", 1.0, job)
    names = {k.rsplit(".", 1)[-1] for k in diff}
    if len(diff) == 1:
        (key,) = diff
        value, base = job.leaves.get(key), ref.get(key)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (value, base)):
            raise ValueError(f"{job.path}: {key} = {value!r} (reference {base!r}) is not numeric")
        if key.rsplit(".", 1)[-1] in HORIZON_LEAVES:
            mult = _horizon(float(value), float(base))
            note = "x on 1 - value" if mult is not None else "no multiplier (reference 1)"
        else:
            mult, note = (float(value) / float(base) if base else None), ""
        return Setting(job.task, _short(key), f"{value:g}", mult, job, note)
    stems = {k.rsplit(".", 1)[0] for k in diff}
    if names <= {"low", "high"} and len(stems) == 1:
        (stem,) = stems
        lo, hi = job.leaves.get(f"{stem}.low"), job.leaves.get(f"{stem}.high")
        rlo, rhi = ref.get(f"{stem}.low"), ref.get(f"{stem}.high")
        mult = math.sqrt(lo * hi / (rlo * rhi))
        note = "both ends" if math.isclose(lo / rlo, hi / rhi, rel_tol=1e-9) else "reshaped range"
        return Setting(job.task, f"{_short(stem)} range", f"({lo:g}, {hi:g})", mult, job, note)
    if len(names) == 1 and names <= set(HORIZON_LEAVES):
        (name,) = names
        values = {job.leaves[k] for k in diff}
        bases = {ref[k] for k in diff}
        if len(values) != 1 or len(bases) != 1:
            raise ValueError(
                f"{job.path}: {name} differs from the reference in {diff} but not to one common "
                f"value ({sorted(values)} against {sorted(bases)})"
            )
        (value,), (base,) = values, bases
        nodes = ", ".join(k.split(".")[2] for k in diff)
        return Setting(
            job.task,
            f"{name} ({nodes})",
            f"{value:g}",
            _horizon(value, base),
            job,
            "x on 1 - value",
        )
    raise ValueError(
        f"{job.path}: differs from the reference configuration in {diff}; a one-at-a-time "
        "sweep varies one parameter (one leaf, one range's low/high, or one discount in "
        "several nodes)"
    )


def place_all(jobs: list[Job], references: list[Job] = ()) -> list[Setting]:
    """Every job of every task placed against its task's reference.

    ``references``: at most one job per task, whose configuration is the
    reference; a task without one takes its most common configuration.
    """
    by_task: dict[str, Job] = {}
    for ref in references:
        if ref.task in by_task:
            raise ValueError(
                f"two reference runs for the {ref.task} task: {by_task[ref.task].path} and "
                f"{ref.path}"
            )
        by_task[ref.task] = ref
    out = []
    for task in TASKS.values():
        mine = [j for j in jobs if j.task == task]
        if mine:
            ref = by_task[task].leaves if task in by_task else reference_leaves(mine)
            out += [place(j, ref) for j in mine]
    return out


# -- outputs ------------------------------------------------------------------------------------


def _fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def count_table(settings: list[Setting]) -> str:
    """Per task and parameter: settings, how many meet each target, how many were incomplete."""
    lines = [
        "| task | parameter | settings | meet speed | meet steps to goal | meet both "
        "| with a capped / failed trial |",
        "|---|---|---|---|---|---|---|",
    ]
    for task in TASKS.values():
        mine = [s for s in settings if s.task == task and s.parameter != "reference"]
        if not mine:
            continue
        groups = sorted({s.parameter for s in mine})
        for parameter in [*groups, "all"]:
            chosen = mine if parameter == "all" else [s for s in mine if s.parameter == parameter]
            cells = [
                task,
                f"**{parameter}**" if parameter == "all" else parameter,
                str(len(chosen)),
                str(sum(s.job.meets_speed() for s in chosen)),
                str(sum(s.job.meets_steps() for s in chosen)),
                str(sum(s.job.meets_speed() and s.job.meets_steps() for s in chosen)),
                str(sum(not s.job.complete for s in chosen)),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def setting_rows(settings: list[Setting], untuned: list[Job] = ()) -> str:
    """Every setting's figures (markdown)."""
    lines = [
        "| task | parameter | value | multiplier | speed (± s.e.) | speed moved "
        "| steps to goal (± s.e.) | ratio | trials complete | censored ep. | speed target "
        "| steps target |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(s.task, s.parameter, s.value, s.multiplier, s.note, s.job) for s in settings]
    rows += [(j.task, "untuned starting point", "-", None, "", j) for j in untuned]
    order = {t: i for i, t in enumerate(TASKS.values())}
    rows.sort(key=lambda r: (order[r[0]], r[1] != "reference", r[1], r[3] or 0.0))
    for task, parameter, value, mult, note, job in rows:
        speed = _fmt(job.speed) + (f" ± {job.speed_sem:.2f}" if job.speed_sem else "")
        steps = _fmt(job.steps, 1) + (f" ± {job.steps_sem:.1f}" if job.steps_sem else "")
        if job.error is None:
            complete = f"{job.complete_trials} / {job.trials}"
        else:  # train.py's error.txt starts with "diverged:" when the divergence guard stopped it
            complete = "diverged" if job.error.startswith("diverged") else "job failed"
        if mult is None:
            mult_text = note or "-"  # e.g. "no multiplier (reference 1)"
        else:
            mult_text = f"{mult:.3g}" + (f" ({note})" if note and note != "x on 1 - value" else "")
        cells = [
            task,
            parameter,
            value,
            mult_text,
            speed,
            _fmt(job.moved_speed),
            steps,
            _fmt(job.ratio),
            complete,
            str(job.censored),
            "yes" if job.meets_speed() else "no",
            "yes" if job.meets_steps() else "no",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _multiplier_label(value: float, _pos=None) -> str:
    """``0.25`` -> ``1/4``, ``2`` -> ``2``: the multipliers as the configs name them."""
    if value >= 1:
        return f"{value:g}"
    inverse = 1 / value
    return f"1/{inverse:.0f}" if abs(inverse - round(inverse)) < 1e-6 else f"{value:.2g}"


def plot_task(settings: list[Setting], task: str, out: Path, untuned: Job | None = None) -> Path:
    """The sensitivity figure of one task (see the module docstring)."""
    mine = [s for s in settings if s.task == task]
    ref = [s for s in mine if s.parameter == "reference"]
    groups = sorted({s.parameter for s in mine if s.parameter != "reference"})
    fig, (ax_steps, ax_speed) = plt.subplots(1, 2, figsize=(12, 4.8))
    colors = plt.get_cmap("tab10")
    for index, parameter in enumerate(groups):
        points = [s for s in mine if s.parameter == parameter and s.multiplier is not None]
        points = sorted(points + ref, key=lambda s: s.multiplier)
        if len(points) <= len(ref):
            continue
        x = [s.multiplier for s in points]
        color = colors(index % 10)
        for ax, key in ((ax_steps, "ratio"), (ax_speed, "speed")):
            y = [getattr(s.job, key) if getattr(s.job, key) is not None else np.nan for s in points]
            ax.plot(x, y, "-", color=color, lw=1.2, label=parameter)
            done = [s.job.complete for s in points]
            ax.scatter(
                x,
                y,
                s=28,
                color=[color if d else "white" for d in done],
                edgecolors=color,
                zorder=3,
            )
    target = PAPER_SPEED[task]
    ax_steps.axhline(RATIO_TARGET, color="k", ls="--", lw=1, label=f"target: {RATIO_TARGET}x")
    ax_speed.axhline(target, color="k", ls="--", lw=1, label=f"paper: {target}")
    if untuned is not None:
        for ax, key in ((ax_steps, "ratio"), (ax_speed, "speed")):
            value = getattr(untuned, key)
            if value is not None:
                ax.axhline(value, color="grey", ls=":", lw=1.5, label="untuned start")
    # rounded: 0.25 computed on 1 - gamma and 0.25 given are one tick, not two
    multipliers = sorted({round(s.multiplier, 9) for s in mine if s.multiplier is not None})
    for ax in (ax_steps, ax_speed):
        ax.set_xscale("log")
        ax.set_xlabel("multiplier of the tuned value (log)")
        # ticks at the multipliers run, labelled 1/4, 1/2, 1, 2, ... (log minor labels overlap)
        ax.xaxis.set_major_locator(FixedLocator(multipliers))
        ax.xaxis.set_major_formatter(FuncFormatter(_multiplier_label))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="major", alpha=0.3)
    ax_steps.set_yscale("log")
    ax_steps.set_ylabel(
        "steps to goal / straight-line steps\n(last 100 episodes of each trial, mean over trials)"
    )
    ax_speed.set_ylabel(
        "commanded speed (the paper's average movement speed)\n"
        "(last 100 episodes of each trial, mean over trials)"
    )
    # the parameters' lines are named once, beside the panels; here only the reference lines
    handles, labels = ax_speed.get_legend_handles_labels()
    keep = [i for i, label in enumerate(labels) if label in (f"paper: {target}", "untuned start")]
    ax_speed.legend([handles[i] for i in keep], [labels[i] for i in keep], fontsize=7)
    trials = max((s.job.trials for s in mine), default=0)
    fig.suptitle(
        f"{task} task: one parameter at a time, {trials} trials each (mean over trials); "
        "gamma and lambda: multiplier of 1 - value; ranges: both ends multiplied; "
        "open marker: a trial capped or failed (misses the targets)",
        fontsize=8,
    )
    fig.tight_layout()
    # the parameters' legend beside the panels, where it hides no point
    fig.legend(
        *ax_steps.get_legend_handles_labels(),
        loc="center left",
        bbox_to_anchor=(1.0, 0.5),
        fontsize=8,
    )
    from coagents.plot import save_figure

    return save_figure(fig, out)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(
        prog="python -m coagents.sensitivity",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("dirs", type=Path, nargs="+", help="multirun or run directories")
    parser.add_argument(
        "--reference",
        type=Path,
        help="the reference runs (one per task; default: each task's most common configuration)",
    )
    parser.add_argument(
        "--untuned", type=Path, help="the untuned starting point's runs (one per task)"
    )
    parser.add_argument("--out", type=Path, default=Path("docs/results/sensitivity"))
    parser.add_argument("--last", type=int, default=100, help="episodes per trial averaged")
    args = parser.parse_args(argv)
    if args.last < 1:
        parser.error(f"--last must be >= 1, got {args.last}")
    paths = []
    for root in args.dirs:
        found = find_jobs(root)
        if not found:
            parser.error(f"{root}: no run directories (.hydra/config.yaml) found")
        paths += found
    extra = {}
    for option in ("reference", "untuned"):
        root = getattr(args, option)
        extra[option] = find_jobs(root) if root else []
        if root and not extra[option]:
            parser.error(f"--{option} {root}: no run directories (.hydra/config.yaml) found")
    untuned_paths = extra["untuned"]
    # the reference runs are settings of the sweep too, wherever they are
    known = {p.resolve() for p in paths}
    paths += [p for p in extra["reference"] if p.resolve() not in known]
    # the untuned runs may sit under a sweep directory given too: they are no sweep setting
    untuned_set = {p.resolve() for p in untuned_paths}
    paths = [p for p in paths if p.resolve() not in untuned_set]
    # only jobs with a result, complete or diverged (the module's docstring)
    excluded = {}
    for path in [*paths, *untuned_paths]:
        status = run_status(path)
        if not (status.complete or status.state == DIVERGED):
            excluded[path.resolve()] = (path, status)
    for path in extra["reference"]:
        if path.resolve() in excluded:
            parser.error(f"--reference {path}: the run is {excluded[path.resolve()][1]}")
    found = len(paths) + len(untuned_paths)
    paths = [p for p in paths if p.resolve() not in excluded]
    untuned_paths = [p for p in untuned_paths if p.resolve() not in excluded]
    if not paths and excluded:
        listed = "; ".join(f"{path}: {status}" for path, status in excluded.values())
        parser.error(
            f"{', '.join(map(str, args.dirs))}: none of the {found} jobs has a result "
            f"(complete, or diverged): {listed}"
        )
    if not paths:
        parser.error("no sweep runs besides the --untuned ones")
    try:
        jobs = [read_job(p, args.last) for p in paths]
        untuned = [read_job(p, args.last) for p in untuned_paths]
        refs = {p.resolve() for p in extra["reference"]}
        settings = place_all(jobs, [j for j in jobs if Path(j.path).resolve() in refs])
    except ValueError as error:
        parser.error(str(error))

    args.out.mkdir(parents=True, exist_ok=True)
    for task in TASKS.values():
        if any(s.task == task for s in settings):
            mine = [j for j in untuned if j.task == task]
            plot_task(
                settings, task, args.out / f"sensitivity_{task}.png", mine[0] if mine else None
            )
    text = (
        "How many settings meet each target (a setting: the mean over its trials; one with a "
        "capped or failed trial meets neither):\n\n"
        + count_table(settings)
        + "\nEvery setting:\n\n"
        + setting_rows(settings, untuned)
    )
    if excluded:
        text += (
            f"\nNot counted: {len(excluded)} of {found} jobs have no result (not complete, not "
            "diverged):\n\n"
            + "".join(f"- {path}: {status}\n" for path, status in excluded.values())
        )
    write_text_atomic(text, args.out / "sensitivity.md")
    record = {
        "settings": [
            {k: v for k, v in asdict(s).items() if k != "job"}
            | {"job": {k: v for k, v in asdict(s.job).items() if k != "leaves"}}
            | {"meets_speed": s.job.meets_speed(), "meets_steps": s.job.meets_steps()}
            for s in settings
        ],
        "untuned": [
            {k: v for k, v in asdict(j).items() if k != "leaves"}
            | {"meets_speed": j.meets_speed(), "meets_steps": j.meets_steps()}
            for j in untuned
        ],
    }
    if excluded:
        record["excluded"] = [
            {"path": str(path), "state": status.state, "detail": status.detail}
            for path, status in excluded.values()
        ]
    write_text_atomic(json.dumps(record, indent=2) + "\n", args.out / "sensitivity.json")
    print(text)
    return text


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
