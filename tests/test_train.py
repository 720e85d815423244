"""``python train.py`` end to end, in subprocesses: outputs, resume, seeds, sweeps, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from coagents.metrics import read_metrics
from tests.helpers import train

ROOT = Path(__file__).resolve().parents[1]
CARTPOLE = ["env=cartpole", "network=generic", "logger.progress=false"]


def without_wall_time(rows):
    return [{k: v for k, v in row.items() if k != "wall_time"} for row in rows]


def tags(run_dir: Path) -> dict[str, list[str]]:
    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"images": 0, "histograms": 0})
    acc.Reload()
    return acc.Tags()


def test_tiny_cartpole_run_writes_events_table_checkpoint_and_plot(tmp_path):
    run = tmp_path / "run"
    train(*CARTPOLE, "trainer.episodes=5", "trainer.trials=2", f"hydra.run.dir={run}")
    rows = read_metrics(run)
    assert sorted((r["trial"], r["episode"]) for r in rows) == [
        (t, e) for t in range(2) for e in range(5)
    ]
    assert all(r["steps"] >= 8 for r in rows)  # CartPole cannot fall in fewer steps
    found = tags(run)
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
    assert (
        checkpoint["trainer"]["step"]
        == json.loads((run / "summary.json").read_text())["global_step"]
    )
    out = tmp_path / "plots"
    result = subprocess.run(
        [sys.executable, "-m", "coagents.plot", str(run), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert (out / "episode_length.png").stat().st_size > 10_000  # CartPole has no goal
    assert (out / "return.png").is_file()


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
    assert all(0 <= r["speed"] <= 3.99 and r["straight_steps"] >= 0 for r in rows)
    summary = json.loads((run / "summary.json").read_text())
    assert len(summary["primitive_speeds"]) == 2 and len(summary["primitive_speeds"][0]) == 10


def test_resume_equals_an_uninterrupted_run(tmp_path):
    common = [*CARTPOLE, "trainer.episodes=8", "trainer.trials=2", "seed=3"]
    train(*common, f"hydra.run.dir={tmp_path / 'whole'}")
    part = tmp_path / "part"
    train(*common, "trainer.stop_after_episodes=3", f"hydra.run.dir={part}")
    interrupted = json.loads((part / "summary.json").read_text())
    assert interrupted["interrupted"] and min(interrupted["episodes_done"]) == 3
    train(
        f"trainer.resume={part}",
        "logger.progress=false",
        f"hydra.run.dir={tmp_path / 'resume-call'}",
    )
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


@pytest.mark.parametrize("launcher", ["joblib", "basic"])
def test_multirun_over_two_seeds_keeps_going_past_a_failed_job(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    train(
        "-m",
        *CARTPOLE,
        "trainer.episodes=2",
        "seed=0,1",
        "trainer.trials=1,0",
        f"hydra/launcher={launcher}",
        f"hydra.sweep.dir={sweep}",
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


@pytest.mark.slow
def test_generic_network_learns_cartpole(tmp_path):
    """+experiment=cartpole: 4 trials x 200 episodes (about 3 minutes here).

    Measured (seed 0): mean steps per episode 442 over episodes 1-20, >= 497 over
    every later block of 20 episodes; a random policy lasts ~22 steps.
    """
    run = tmp_path / "cartpole"
    train("+experiment=cartpole", "logger.progress=false", f"hydra.run.dir={run}")
    rows = read_metrics(run)
    last = [r["steps"] for r in rows if r["episode"] >= 150]
    assert sum(last) / len(last) > 400
    first = [r["steps"] for r in rows if r["episode"] < 5]
    assert sum(first) / len(first) < sum(last) / len(last)
