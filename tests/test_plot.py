"""Publication plots: task labels, one curve per config of a sweep (mean +- s.e. over
seeds, by hand), titles, smoothing, the legend outside the curves, censored episodes."""

from __future__ import annotations

import errno
import json
import math
import os

import matplotlib.figure
import numpy as np
import pytest
import torch

import coagents.plot as plot
from coagents.plot import config_key, main, metric_figure, run_curve, sweep_curves
from tests.figure_checks import assert_drawn_png
from tests.helpers import DAMAGED_TABLES


def write_run(path, steps, task=None, overrides=None, censored=()):
    """A finished run (its ``summary.json`` written as the trainer ends one): ``steps``:
    {trial: [length per episode]}; ``censored``: (trial, episode) pairs."""
    path.mkdir(parents=True)
    summary = {"episodes": max(map(len, steps.values())), "interrupted": False}
    (path / "summary.json").write_text(json.dumps(summary))
    rows = [
        {
            "trial": t,
            "episode": e,
            "steps": s,
            "return": -s,
            "censored": (t, e) in censored,
        }
        for t, lengths in steps.items()
        for e, s in enumerate(lengths)
    ]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if task is not None:
        (path / "task.json").write_text(json.dumps(task))
    if overrides is not None:
        (path / ".hydra").mkdir()
        (path / ".hydra" / "overrides.yaml").write_text(
            "".join(f"- {item}\n" for item in overrides)
        )
    return path


GOAL = {"task": "lidar_room", "goal": True, "labels": {"steps": "steps to goal"}}
NO_GOAL = {"task": "generic", "goal": False, "labels": {"steps": "episode length"}}


def test_config_key_drops_seed_and_run_control():
    items = ["seed=3", "trainer.k=1", "logger.progress=false", "hydra/launcher=joblib", "+a=2"]
    assert config_key(items) == "+a=2, trainer.k=1"
    assert config_key(["seed=0"]) == "defaults"


def test_a_sweep_is_one_curve_per_config_with_the_spread_over_seeds(tmp_path):
    sweep = tmp_path / "sweep"
    # config k=0: seeds 0 and 1, two trials each; config k=1: one seed
    write_run(sweep / "0-seed=0,k=0", {0: [10, 4], 1: [20, 6]}, overrides=["seed=0", "k=0"])
    write_run(sweep / "1-seed=1,k=0", {0: [30, 8], 1: [40]}, overrides=["seed=1", "k=0"])
    write_run(sweep / "2-seed=0,k=1", {0: [5, 5], 1: [7, 9]}, overrides=["seed=0", "k=1"])
    (sweep / "multirun.yaml").write_text("not a job\n")
    curves = {c.label: c for c in sweep_curves(sweep, "steps")}
    assert set(curves) == {"k=0", "k=1 (one seed)"}
    k0 = curves["k=0"]
    # per seed, the mean over its trials: seed 0 -> 15, 5; seed 1 -> 35, 8
    np.testing.assert_allclose(k0.mean, [25.0, 6.5])
    np.testing.assert_allclose(k0.sem, [np.std([15, 35], ddof=1) / math.sqrt(2), 1.5])
    assert (k0.n, k0.unit) == (2, "seeds")
    k1 = curves["k=1 (one seed)"]
    assert (k1.n, k1.unit) == (2, "trials")  # one seed: the spread over its trials
    np.testing.assert_allclose(k1.mean, [6.0, 7.0])


def test_labels_follow_the_task_and_files_are_named_after_them(tmp_path, monkeypatch):
    calls = []

    def record(curves, out, label, window, title, **kwargs):
        calls.append((out.name, label, window, title))
        return out

    monkeypatch.setattr(plot, "plot_metric", record)
    goal = write_run(tmp_path / "goal", {0: [10, 5]}, task=GOAL)
    plain = write_run(tmp_path / "plain", {0: [10, 5]}, task=NO_GOAL)
    main([str(goal), "--no-primitives"])
    assert calls == [
        ("steps_to_goal.png", "steps to goal", 10, "Steps to goal per episode"),
        ("return.png", "undiscounted return", 10, "Undiscounted return per episode"),
    ]
    calls.clear()
    main([str(plain), "--no-primitives", "--metric", "steps"])
    assert calls == [("episode_length.png", "episode length", 10, "Episode length per episode")]
    calls.clear()
    main([str(plain), "--no-primitives", "--metric", "steps", "--goal", "--smooth", "3"])
    assert calls[0][:3] == ("steps_to_goal.png", "steps to goal", 3)


def test_figure_has_a_title_log_y_for_goals_and_the_legend_outside(tmp_path):
    rows = [
        {"trial": t, "episode": e, "steps": 100 - e + t, "censored": (t, e) == (1, 19)}
        for t in range(2)
        for e in range(20)
    ]
    curve = run_curve("CN", rows, "steps")
    assert curve.legend() == "CN (n = 2 trials; 1 censored ep.)"
    fig = metric_figure([curve], "steps to goal", window=10, title="Steps to goal per episode")
    ax = fig.axes[0]
    assert ax.get_title() == "Steps to goal per episode" and ax.get_yscale() == "log"
    assert ax.get_ylabel() == "steps to goal (mean ± s.e.)"
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    assert legend.x0 >= ax.get_window_extent().x1  # right of the axes, not over the curves
    notes = " ".join(t.get_text() for t in fig.texts)
    assert "10-episode moving average" in notes and "standard error over trials" in notes
    # per-episode mean 100.5 - e; the trailing 10-episode average at e = 10 covers e = 1..10
    line = ax.get_lines()[0].get_ydata()
    assert line[0] == pytest.approx(100.5) and line[10] == pytest.approx(100.5 - 5.5)
    fig = metric_figure([run_curve("CN", rows, "steps")], "return")
    assert fig.axes[0].get_yscale() == "linear"


def test_command_writes_the_figures_for_runs_and_sweeps(tmp_path):
    run = write_run(tmp_path / "run", {0: [10, 5, 3], 1: [12, 6, 4]}, task=GOAL)
    sweep = tmp_path / "sweep"
    write_run(sweep / "0-seed=0", {0: [9, 4, 2]}, task=GOAL, overrides=["seed=0"])
    write_run(sweep / "1-seed=1", {0: [11, 5, 3]}, task=GOAL, overrides=["seed=1"])
    out = tmp_path / "figs"
    written = main([str(run), str(sweep), "--labels", "one run", "sweep", "--out", str(out)])
    assert [p.name for p in written] == ["steps_to_goal.png", "return.png"]
    for path in written:
        assert_drawn_png(path)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "figs")])  # neither a run nor a sweep


# -- one line, not a traceback (issue 9) --------------------------------------------------------
def lidar_run(path, trials=2):
    """A LIDAR-room run with a checkpoint of ``trials`` trials' motor primitives (10 x 50)."""
    from coagents.checkpoint import save_atomic

    write_run(path, {t: [40, 30] for t in range(trials)}, task=GOAL)
    state = {"learner": {"nodes.primitives.weight": torch.zeros(trials, 500, 2)}}
    save_atomic(state, path / "checkpoint.pt")
    return path


def test_a_trial_the_run_does_not_have_is_one_line_naming_the_argument(tmp_path, capsys):
    run = lidar_run(tmp_path / "run")
    assert (tmp_path / "run" / "primitives_run.png") in main([str(run), "--trial", "1"])
    with pytest.raises(SystemExit) as info:
        main([str(run), "--trial", "2"])
    assert info.value.code == 2
    assert capsys.readouterr().err.splitlines() == [f"[plot] --trial 2: {run} has trials 0..1"]


def test_a_damaged_checkpoint_is_one_line_naming_the_file(tmp_path, capsys):
    run = lidar_run(tmp_path / "run")
    (run / "checkpoint.pt").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(SystemExit) as info:
        main([str(run)])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"[plot] {run / 'checkpoint.pt'} is damaged or not a checkpoint")


def test_an_unwritable_output_directory_is_one_line_naming_the_figure(
    tmp_path, capsys, monkeypatch
):
    run = write_run(tmp_path / "run", {0: [10, 20]}, task=NO_GOAL)

    def read_only(self, path, **kwargs):  # as on a read-only disk (root ignores chmod)
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", read_only)
    with pytest.raises(SystemExit) as info:
        main([str(run)])
    assert info.value.code == 4
    assert capsys.readouterr().err.splitlines() == [
        f"[plot] cannot write {run / 'episode_length.png'}: Read-only file system (choose a "
        "writable directory with --out)"
    ]
    assert sorted(p.name for p in run.iterdir()) == ["metrics.jsonl", "summary.json", "task.json"]


# -- short, uneven and mixed runs (review of what a researcher does with finished runs) ---------
def test_the_moving_average_averages_the_episodes_so_far_and_skips_missing_values():
    # at the start the window holds only the episodes so far (it was padded with
    # episode 0: 10, 11, 13 for a 10-episode window, a curve that was never measured)
    np.testing.assert_allclose(plot.smooth(np.array([10.0, 20.0, 30.0]), 10), [10, 15, 20])
    np.testing.assert_allclose(plot.smooth(np.array([1.0, 2, 3, 4, 5]), 2), [1, 1.5, 2.5, 3.5, 4.5])
    # a missing value (a null return) leaves its neighbours' averages (it blanked the window)
    np.testing.assert_allclose(
        plot.smooth(np.array([1.0, np.nan, 3.0, 5.0]), 2), [1.0, 1.0, 3.0, 4.0]
    )
    assert np.isnan(plot.smooth(np.array([np.nan, 1.0]), 1)[0])


def test_the_legend_gives_the_range_of_n_where_trials_reach_different_lengths(tmp_path):
    run = write_run(tmp_path / "run", {0: [10, 20, 30], 1: [12], 2: [14, 16]})
    curve = run_curve("CN", plot.read_metrics(run), "steps")
    np.testing.assert_allclose(curve.mean, [12.0, 18.0, 30.0])
    assert curve.legend() == "CN (n = 1\u20133 trials)"  # episode 3 is trial 0's alone
    # a trial without a finished episode is not counted (trial 1 here: n was 3)
    rows = [r for r in plot.read_metrics(run) if r["trial"] != 1]
    assert run_curve("CN", rows, "steps").legend() == "CN (n = 1\u20132 trials)"


def test_a_run_of_one_episode_is_drawn_as_a_point_on_whole_episode_ticks():
    rows = [{"trial": t, "episode": 0, "steps": 300 + t, "censored": True} for t in range(3)]
    fig = metric_figure([run_curve("CN", rows, "steps")], "steps to goal")
    ax = fig.axes[0]
    points = [line for line in ax.get_lines() if line.get_marker() not in ("None", None, "")]
    assert points and list(points[0].get_ydata()) == [pytest.approx(301.0)]
    fig.canvas.draw()
    assert all(float(t).is_integer() for t in ax.get_xticks())


def test_a_sweep_over_two_tasks_is_titled_and_labelled_for_both(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(plot, "plot_metric", lambda c, out, label, w, title, **kw: calls.append(
        (label, title)) or out)  # fmt: skip
    sweep = tmp_path / "sweep"
    for job, (name, task, env) in enumerate(
        [("env=lidar_room", GOAL, "LidarRoom-v0"), ("env=cartpole", NO_GOAL, "CartPole-v1")]
    ):
        path = write_run(sweep / f"{job}-{name}", {0: [40, 30]}, task=task, overrides=[name])
        (path / ".hydra" / "config.yaml").write_text(f"env:\n  id: {env}\n")
    main([str(sweep), "--no-primitives", "--metric", "steps"])
    # the first job's task and env named both curves: "steps to goal", "..., LidarRoom-v0"
    assert calls == [("episode length", "Episode length per episode")]


@pytest.mark.parametrize("content, says", DAMAGED_TABLES)
def test_a_damaged_table_is_one_line_naming_it(tmp_path, capsys, content, says):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text(content)
    with pytest.raises(SystemExit) as info:
        main([str(run), "--out", str(tmp_path / "figs")])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"[plot] {run / 'metrics.jsonl'}, ") and says in line


def test_a_td_error_column_is_labelled_with_what_it_measures():
    assert plot.metric_label("td_abs/agent", NO_GOAL, None) == "mean |TD error| of agent"
    assert plot.file_name("td_abs/agent", "mean |TD error| of agent") == "td_abs_agent"


def test_every_metric_is_checked_before_the_first_figure_is_written(tmp_path, capsys):
    """A misspelt second ``--metric`` stopped the command after the first figure was written."""
    run = write_run(tmp_path / "run", {0: [10, 5]}, task=NO_GOAL)
    out = tmp_path / "figures"
    with pytest.raises(SystemExit) as stopped:
        main([str(run), "--no-primitives", "--out", str(out), "--metric", "steps", "retrun"])
    assert stopped.value.code == 2
    assert "--metric retrun: no run has values in that column" in capsys.readouterr().err
    assert not out.exists()  # nothing written, not even the steps figure
