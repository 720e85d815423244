"""``python train.py`` end to end, in subprocesses: outputs, resume, seeds, sweeps, errors."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from coagents.metrics import read_metrics
from envs.batched_room import BatchedLidarRoom
from envs.task import expected_primitive_speeds
from tests.figure_checks import assert_drawn_png
from tests.helpers import ROOT, train

CARTPOLE = ["env=cartpole", "logger.progress=false"]  # env=cartpole selects network=generic


def without_wall_time(rows):
    return [{k: v for k, v in row.items() if k != "wall_time"} for row in rows]


def tags(run_dir: Path) -> dict[str, list[str]]:
    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"images": 0, "histograms": 0})
    acc.Reload()
    return acc.Tags()


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag of a run's TensorBoard events: ``[(step, value), ...]``."""
    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return {
        tag: [(e.step, pytest.approx(e.value, rel=1e-6)) for e in acc.Scalars(tag)]
        for tag in acc.Tags()["scalars"]
    }


def test_tiny_cartpole_run_writes_events_table_checkpoint_and_plot(tmp_path):
    run = tmp_path / "run"
    train(*CARTPOLE, "trainer.episodes=5", "trainer.trials=2", f"hydra.run.dir={run}")
    rows = read_metrics(run)
    assert sorted((r["trial"], r["episode"]) for r in rows) == [
        (t, e) for t in range(2) for e in range(5)
    ]
    # CartPole-v1 pays +1 per step, the last included, and cuts episodes at 500 steps (a
    # truncation, not a terminal state): the table's columns must agree with that
    for r in rows:
        assert r["return"] == r["steps"] and 1 <= r["steps"] <= 500, r
        assert r["terminated"] == (r["steps"] < 500), r
    # the trials step in lockstep: an episode ends at its trial's running step count
    for t in range(2):
        own = sorted((r for r in rows if r["trial"] == t), key=lambda r: r["episode"])
        ends = [sum(r["steps"] for r in own[: i + 1]) for i in range(len(own))]
        assert [r["global_step"] for r in own] == ends, t
    summary = json.loads((run / "summary.json").read_text())
    totals = [sum(r["steps"] for r in rows if r["trial"] == t) for t in range(2)]
    assert summary["global_step"] == max(totals) and summary["episodes_done"] == [5, 5]
    found = tags(run)
    events = scalars(run)
    for t in range(2):  # TensorBoard's per-trial curves are the table's rows
        own = sorted((r for r in rows if r["trial"] == t), key=lambda r: r["episode"])
        expected = [(r["global_step"], float(r["steps"])) for r in own]
        assert events[f"trials/episode_steps/{t:02d}"] == expected, t
    for tag in (
        "charts/episode_steps",
        "charts/episode_return",
        "charts/steps_per_second",
        "trials/episode_steps/00",
        "trials/episode_return/01",
        "losses/td_abs/agent",
    ):
        assert tag in found["scalars"], tag
    assert any(t.startswith("coagents/agent/") for t in found["histograms"])
    assert "config/text_summary" in found["tensors"]
    assert "hparams/final_episode_steps" in found["scalars"]
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=True)
    assert checkpoint["trainer"]["step"] == summary["global_step"]
    log = (run / "train.log").read_text()  # train.log holds what the run printed
    assert "[train] done:" in log and f"[train] writing {run}" in log
    out = tmp_path / "plots"
    result = subprocess.run(
        [sys.executable, "-m", "coagents.plot", str(run), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    # CartPole has no goal: its lengths are "episode length", never "steps to goal"; a
    # generic network has no motor primitives to draw. (What the figures show is tested
    # by hand in test_plot.py.)
    written = [Path(line) for line in result.stdout.split()]
    assert written == [out / "episode_length.png", out / "return.png"]
    assert sorted(p.name for p in out.iterdir()) == ["episode_length.png", "return.png"]
    for path in written:
        assert_drawn_png(path)


def test_lidar_run_logs_speeds_primitives_and_images(tmp_path):
    run = tmp_path / "lidar"
    train(
        "trainer.episodes=2",
        "trainer.trials=2",
        "trainer.episode_step_cap=150",
        "logger.progress=false",
        "logger.image_every=1",
        "logger.histogram_every=1",
        "env.render=true",
        f"hydra.run.dir={run}",
    )
    found = tags(run)
    for tag in (
        "charts/commanded_speed",
        "charts/moved_speed",
        "charts/straight_line_steps",
        "coagents/primitives/expected_speed/01",
        "coagents/primitives/expected_speed/10",
        "losses/td_abs/critic",
        "losses/td_abs/features",
    ):
        assert tag in found["scalars"], tag
    assert {"images/motor_primitives", "images/environment"} <= set(found["images"])
    assert "coagents/features/weight" in found["histograms"]
    rows = read_metrics(run)
    room = BatchedLidarRoom(1)
    # At the start every actuator fires with p = 1/2, so the commanded speed is that of
    # uniformly random patterns: 0.785 (per-step s.d. 0.41; by Monte Carlo below). Over
    # 4 x 150 steps the mean's s.e. is 0.017, and two short episodes barely move the
    # primitives (measured: 0.767). 0.08 is ~5 s.e.; a sum instead of a mean, another unit
    # or the maximum speed (3.98) is far outside.
    g = torch.Generator().manual_seed(0)
    random_speed = room.action_velocity(torch.rand(50_000, 50, generator=g) < 0.5).norm(dim=-1)
    speed = sum(r["speed"] for r in rows) / len(rows)
    assert abs(speed - random_speed.mean().item()) < 0.08, speed
    # the speed moved is another measurement (velocity noise and walls included), close
    # to the commanded one in an open room (measured: within 0.01 per episode)
    for r in rows:
        assert r["moved_speed"] != r["speed"] and abs(r["moved_speed"] - r["speed"]) < 0.1, r
        # ceil((|p0 - (5, 5)| - 1) / 0.398): an integer, at most 16 (a corner of the room)
        assert r["straight_steps"] == int(r["straight_steps"]) and 0 <= r["straight_steps"] <= 16
    events = scalars(run)  # the dashboard's speed is the mean over trials of the table's
    for step in sorted({r["global_step"] for r in rows}):
        at = [r["speed"] for r in rows if r["global_step"] == step]
        assert (step, sum(at) / len(at)) in events["charts/commanded_speed"], step
    # summary.json's primitive speeds are those of the final primitives in the checkpoint
    summary = json.loads((run / "summary.json").read_text())
    weight = torch.load(run / "checkpoint.pt", weights_only=True)["learner"]
    p = torch.sigmoid(weight["nodes.primitives.weight"][..., 0]).view(2, 10, 50)
    expected = expected_primitive_speeds(room.action_velocity, p)
    torch.testing.assert_close(torch.tensor(summary["primitive_speeds"]), expected)
    thresholded = room.action_velocity((p > 0.5).float()).norm(dim=-1)
    torch.testing.assert_close(
        torch.tensor(summary["primitive_thresholded_speeds"]).float(), thresholded
    )


def test_resume_equals_an_uninterrupted_run(tmp_path):
    common = [*CARTPOLE, "trainer.episodes=8", "trainer.trials=2", "seed=3"]
    train(*common, f"hydra.run.dir={tmp_path / 'whole'}")
    part = tmp_path / "part"
    train(*common, "trainer.stop_after_episodes=3", f"hydra.run.dir={part}")
    interrupted = json.loads((part / "summary.json").read_text())
    assert interrupted["interrupted"] and min(interrupted["episodes_done"]) == 3
    train(f"trainer.resume={part}", "logger.progress=false")
    whole, resumed = read_metrics(tmp_path / "whole"), read_metrics(part)
    assert len(whole) == 16
    assert without_wall_time(resumed) == without_wall_time(whole)
    assert not json.loads((part / "summary.json").read_text())["interrupted"]


def test_same_seed_same_metrics_other_seed_other_metrics(tmp_path):
    common = [*CARTPOLE, "trainer.episodes=4", "trainer.trials=2"]
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        train(*common, f"seed={seed}", f"hydra.run.dir={tmp_path / name}")
    a, b, c = (without_wall_time(read_metrics(tmp_path / n)) for n in "abc")
    assert a == b
    assert [r["steps"] for r in a] != [r["steps"] for r in c]


def test_bad_override_fails_fast_with_the_key(tmp_path):
    result = train("trainer.episodes=-3", f"hydra.run.dir={tmp_path}", check=False)
    assert result.returncode == 2
    assert "trainer.episodes must be an integer >= 1, got -3" in result.stderr
    assert not (tmp_path / "metrics.jsonl").exists()
    result = train("trainer.epsiodes=3", f"hydra.run.dir={tmp_path}", check=False)
    assert result.returncode != 0 and "trainer.epsiodes" in result.stderr


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["trainer.episdoes=5"], "Could not override 'trainer.episdoes'. To append to your "
         "config use +trainer.episdoes=5 (Key 'episdoes' not in 'TrainerConfig')"),
        (["trainer.episodes=abc"], "Error merging override trainer.episodes=abc (Value 'abc' of "
         "type 'str' could not be converted to Integer)"),
        (["env=nope"], "In 'config': Could not find 'env/nope' Available options in 'env': "
         "acrobot cartpole gym lidar_room lidar_room_modified mountain_car "
         "mountain_car_continuous pendulum"),
        (["-m", "seed=0,1", "trainer.episodes=2,abc"], "Error merging override "
         "trainer.episodes=abc (Value 'abc' of type 'str' could not be converted to Integer)"),
    ],
    ids=["misspelt key", "wrong type", "unknown group option", "a sweep's second job"],
)  # fmt: skip
def test_a_config_error_hydra_finds_exits_2_with_one_line_and_leaves_nothing(tmp_path, args, line):
    """Issue 6: Hydra reported these with exit 1 (a bug, docs/runs.md), a sweep after writing
    its multirun.yaml."""
    flags, overrides = args[:1] if args[0] == "-m" else [], [a for a in args if a != "-m"]
    result = train(*flags, *CARTPOLE, *overrides, cwd=tmp_path, check=False)  # env=: last
    assert result.returncode == 2
    assert result.stderr.splitlines() == [f"[train] config error: {line}"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("launcher", ["joblib", "basic"])
def test_multirun_over_two_seeds_keeps_going_past_a_failed_job_then_exits_1(tmp_path, launcher):
    """Issue 15.5: the sweep finishes every job, then exits 1 and names the failed ones.

    No ``hydra.sweep.dir``: the sweep names its own directory (issue 14.1).
    """
    result = train(
        "-m",
        *CARTPOLE,
        "trainer.episodes=2",
        "seed=0,1",
        "trainer.trials=1,0",
        f"hydra/launcher={launcher}",
        cwd=tmp_path,
        check=False,
    )
    (sweep,) = (tmp_path / "multirun").glob("*/*-generic-CartPole-v1")
    assert result.returncode == 1, result.stderr
    assert "[sweep] 2 of 4 jobs failed:" in result.stderr
    assert "1-env=cartpole,seed=0,trainer.episodes=2,trainer.trials=0: config error" in (
        result.stderr
    )
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert len(jobs) == 4
    finished = [j for j in jobs if (j / "summary.json").is_file()]
    failed = [j for j in jobs if (j / "error.txt").is_file()]
    assert len(finished) == 2 and len(failed) == 2
    assert "trainer.trials must be an integer >= 1" in failed[0].joinpath("error.txt").read_text()
    seeds = {
        json.loads((j / ".hydra" / "config.yaml").read_text().split("seed: ")[1][0])
        for j in finished
    }
    assert seeds == {0, 1}


def in_shell(script: str, cwd: Path) -> subprocess.CompletedProcess:
    """``script`` run by bash, with ``python train.py`` standing for this checkout's train.py."""
    script = script.replace("python train.py ", '"$PYTHON" "$TRAIN" ')
    env = {**os.environ, "PYTHON": sys.executable, "TRAIN": str(ROOT / "train.py")}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return subprocess.run(
        ["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def test_a_sweeps_stopped_jobs_resume_as_printed_and_with_the_loop_of_docs_runs_md(tmp_path):
    """Issue 1: a job's directory holds ``=`` and ``,``, which Hydra's grammar refused."""
    common = [*CARTPOLE, "trainer.trials=1", "trainer.episodes=3"]
    result = train("-m", *common, "seed=0,1", "trainer.stop_after_episodes=1", cwd=tmp_path)
    (sweep,) = (tmp_path / "multirun").glob("*/*-generic-CartPole-v1")
    printed = re.findall(r"^\[sweep\] stopped: (.+?); resume: (.+)$", result.stderr, re.M)
    names = [
        f"{i}-env=cartpole,seed={i},trainer.episodes=3,trainer.stop_after_episodes=1,"
        "trainer.trials=1"
        for i in (0, 1)
    ]  # fmt: skip (logger.* is not in the name)
    assert [name for name, _ in printed] == names
    resumed = in_shell(printed[0][1], tmp_path)  # the command as the sweep printed it
    assert resumed.returncode == 0, resumed.stderr
    (loop,) = re.findall(r"^ +(for d in .*done)$", (ROOT / "docs" / "runs.md").read_text(), re.M)
    loop = loop.replace("multirun/DATE/TIME-NAME", str(sweep.relative_to(tmp_path)))
    resumed = in_shell(loop, tmp_path)  # job 0 is done by now; job 1 resumes
    assert resumed.returncode == 0, resumed.stderr
    assert "has finished its 3 episodes; nothing to resume" in resumed.stdout
    for name in names:
        summary = json.loads((sweep / name / "summary.json").read_text())
        assert summary["episodes_done"] == [3] and not summary["interrupted"], name
        assert sorted(r["episode"] for r in read_metrics(sweep / name)) == [0, 1, 2]


def test_submitit_local_launcher_runs_a_job(tmp_path):
    sweep = tmp_path / "sweep"
    train(
        "-m",
        *CARTPOLE,
        "trainer.episodes=2",
        "seed=5",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=5",
        f"hydra.sweep.dir={sweep}",
    )
    summaries = list(sweep.rglob("summary.json"))
    assert len(summaries) == 1
    assert json.loads(summaries[0].read_text())["episodes_done"] == [2]


def test_a_sweep_whose_jobs_all_finish_exits_0(tmp_path):
    result = train("-m", *CARTPOLE, "trainer.episodes=1", "seed=0,1", f"hydra.sweep.dir={tmp_path}")
    assert result.returncode == 0 and "[sweep]" not in result.stderr


@pytest.mark.slow
def test_generic_network_learns_cartpole(tmp_path):
    """+experiment=cartpole: 4 trials x 200 episodes (76 s on the busy 2-core machine).

    Measured (seed 0, 2026-12-16): mean steps per episode 448 over episodes 1-20,
    490 over 21-40, 498 over 41-60 and 500 (the time limit) in every episode from
    61 on; a random policy lasts ~22 steps. The threshold (400 over episodes
    150-199) leaves a margin of 100 steps below what was reached.
    """
    run = tmp_path / "cartpole"
    train("+experiment=cartpole", "logger.progress=false", f"hydra.run.dir={run}")
    rows = read_metrics(run)
    last = [r["steps"] for r in rows if r["episode"] >= 150]
    assert sum(last) / len(last) > 400
    first = [r["steps"] for r in rows if r["episode"] < 5]
    assert sum(first) / len(first) < sum(last) / len(last)
