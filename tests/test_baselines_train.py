"""The baselines through train.py, the paper's grids, the pick-best command and the benchmark."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from coagents.baselines import KohlStone, NaturalActorCritic, bench, sweep
from coagents.config import register_configs, validate
from coagents.experiment import build_env, build_learner
from coagents.metrics import read_metrics
from tests.figure_checks import assert_drawn_png
from tests.helpers import train

ROOT = Path(__file__).resolve().parents[1]
QUICK = ["logger.progress=false", "trainer.trials=2", "trainer.episode_step_cap=60"]


def composed(*overrides: str):
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def values(text: str) -> list[float | str]:
    out = []
    for item in text.split(","):
        try:
            out.append(float(item))
        except ValueError:
            out.append(item)
    return out


def test_the_grids_are_the_papers():
    ks = composed("+experiment=ks_grid")
    params = {k: values(v) for k, v in ks.hydra.sweeper.params.items()}
    assert params["baseline.t"] == [1, 2, 5, 10, 50, 100, 200, 500, 1000, 2000, 5000]
    assert params["baseline.eta"] == [0.001, 0.01, 0.1, 0.2, 0.5, 1, 2, 5]
    assert params["baseline.epsilon"] == [0.001, 0.01, 0.1, 0.2, 0.5, 1, 2, 5]
    bases = [f"{kind}:{n}" for kind in ("fourier", "polynomial") for n in range(4)]
    assert sorted(params["baseline.basis"]) == sorted(["identity", *bases])
    assert ks.baseline._target_ == "coagents.baselines.KohlStone"
    nac = composed("+experiment=nac_grid")
    params = {k: values(v) for k, v in nac.hydra.sweeper.params.items()}
    assert params == {
        "baseline.beta": [0, 0.5, 0.9, 0.99],
        "baseline.alpha": [0.001, 0.01, 0.1, 0.5, 1.0],
        "baseline.lam": [0, 0.5, 0.9],
        "baseline.gamma": [0.99, 0.9],
        "baseline.update_every": [3000, 6000, 10000, 20000, 50000],
    }
    assert nac.baseline.basis == "identity" and nac.trainer.failure_steps == 1_000_000
    for name in ("ks_grid_small", "nac_grid_small"):
        assert composed(f"+experiment={name}").hydra.sweeper.params
    for name in ("ks_grid", "nac_grid"):  # both launcher presets take the grids
        slurm = composed(f"+experiment={name}", "hydra/launcher=slurm")
        assert "submitit" in slurm.hydra.launcher._target_ and slurm.hydra.sweeper.params
        assert (
            "joblib"
            in composed(f"+experiment={name}", "hydra/launcher=local").hydra.launcher["_target_"]
        )


@pytest.mark.parametrize(("name", "cls"), [("ks", KohlStone), ("nac", NaturalActorCritic)])
def test_baseline_configs_build_on_the_lidar_room(name, cls):
    cfg = composed(f"baseline={name}", "trainer.trials=2")
    validate(cfg)
    env = build_env(cfg)
    learner = build_learner(cfg, env)
    assert isinstance(learner, cls) and learner.batch_size == 2
    assert learner.act(env.reset(seed=0)).shape == (2, 50)
    env.close()
    if name == "nac":
        assert learner.n_stats == 1071


def tags(run: Path) -> dict[str, list[str]]:
    acc = EventAccumulator(str(run / "tb"), size_guidance={"histograms": 0})
    acc.Reload()
    return acc.Tags()


@pytest.mark.parametrize(
    ("overrides", "score"),
    [
        (["env=cartpole"], "return"),  # (once neg_steps everywhere: K&S learned to fail fast)
        (["env=gym", "env.id=Acrobot-v1"], "return"),
        ([], "neg_steps"),  # the LIDAR room, the default env
        (["env=lidar_room_modified"], "neg_steps"),
        (["+experiment=ks_fig2"], "neg_steps"),
        (["env=cartpole", "baseline.score=neg_steps"], "neg_steps"),
    ],
)
def test_ks_scores_by_the_env_s_choice(overrides, score):
    cfg = composed("baseline=ks", *overrides)
    assert cfg.baseline.score == score


@pytest.mark.parametrize("name", ["ks", "nac", "random"])
def test_apca_k_is_refused_for_a_baseline(name):
    # (it was accepted, printed in the header and logged as apca_k, and did nothing)
    from coagents.errors import ConfigError

    with pytest.raises(ConfigError, match=r"trainer.k=2: APCA\(k\).*use trainer.k=0"):
        validate(composed(f"baseline={name}", "env=cartpole", "trainer.k=2"))
    validate(composed(f"baseline={name}", "env=cartpole", "trainer.k=0"))


def test_both_baselines_train_resume_exactly_and_plot_with_the_network(tmp_path):
    runs = {}
    for name, extra in (("ks", ["baseline.t=2"]), ("nac", ["baseline.update_every=40"])):
        run = tmp_path / name
        train(f"baseline={name}", *QUICK, *extra, "trainer.episodes=4", f"hydra.run.dir={run}")
        runs[name] = run
        rows = read_metrics(run)
        assert sorted((r["trial"], r["episode"]) for r in rows) == [
            (t, e) for t in range(2) for e in range(4)
        ]
        summary = json.loads((run / "summary.json").read_text())
        assert summary["failed_trials"] == [] and not summary["interrupted"]
        found = tags(run)
        for tag in ("charts/episode_steps", "trials/episode_steps/01", "charts/commanded_speed"):
            assert tag in found["scalars"], tag
        assert "coagents/policy/weight" in found["histograms"]
        checkpoint = torch.load(run / "checkpoint.pt", weights_only=True)
        assert checkpoint["trainer"]["step"] == summary["global_step"]
    assert "losses/td_abs/td" in tags(runs["nac"])["scalars"]
    assert json.loads((runs["nac"] / "summary.json").read_text())["global_step"] > 40

    # NAC (the most state: A, b, z, the block buffer, v, w, the generator) resumes exactly
    part = tmp_path / "nac_part"
    common = ["baseline=nac", *QUICK, "baseline.update_every=40", "trainer.episodes=4"]
    train(*common, "trainer.stop_after_episodes=2", f"hydra.run.dir={part}")
    assert json.loads((part / "summary.json").read_text())["interrupted"]
    train(f"trainer.resume={part}", "logger.progress=false")

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]

    assert strip(read_metrics(part)) == strip(read_metrics(runs["nac"]))

    out = tmp_path / "plots"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "coagents.plot",
            str(runs["ks"]),
            str(runs["nac"]),
            "--out",
            str(out),
        ]
        + ["--labels", "K&S", "NAC"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    written = [Path(line) for line in result.stdout.split()]
    assert written[:2] == [out / "steps_to_goal.png", out / "return.png"]  # the LIDAR room's
    for path in written:
        assert_drawn_png(path)


def fake_job(root: Path, num: int, params: dict, steps: dict[int, list[int]], **summary) -> Path:
    name = f"{num}-" + ",".join(f"{k}={v}" for k, v in params.items())
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(
        "".join(f"- {k}={v}\n" for k, v in params.items())
    )
    with open(job / "metrics.jsonl", "w") as handle:
        for trial, lengths in steps.items():
            for episode, n in enumerate(lengths):
                row = {"trial": trial, "episode": episode, "steps": n, "return": 0.0}
                handle.write(json.dumps(row) + "\n")
    if summary.get("error"):
        (job / "error.txt").write_text(summary.pop("error"))
    if summary.pop("finished", True):
        base = {"trials": len(steps), "failed_trials": [], "interrupted": False}
        (job / "summary.json").write_text(json.dumps({**base, **summary}))
    return job


def test_pick_best_ranks_by_failures_then_steps(tmp_path, capsys):
    root = tmp_path / "sweep"
    # job 0: no failures, slow; job 1: fast but trial 1 failed; job 2: no failures, fast
    fake_job(root, 0, {"baseline.eta": 0.1}, {0: [900, 500, 300], 1: [800, 400, 100]})
    fake_job(root, 1, {"baseline.eta": 1}, {0: [50, 30, 10], 1: [40]}, failed_trials=[1])
    fake_job(root, 2, {"baseline.eta": 2}, {0: [60, 40, 20], 1: [60, 20, 40]})
    fake_job(root, 3, {"baseline.eta": 5}, {0: [5]}, error="diverged: boom")
    fake_job(root, 4, {"baseline.eta": "fourier\\:1"}, {0: [7, 7]}, finished=False)
    rows = sweep.main([str(root), "--last", "2"])
    by_job = {r["job"].split("-")[0]: r for r in rows}
    assert [r["job"].split("-")[0] for r in rows] == ["2", "0", "1", "4", "3"]
    assert by_job["0"]["mean_steps"] == pytest.approx((400 + 250) / 2)
    assert by_job["1"]["failure_rate"] == 0.5 and by_job["1"]["mean_steps"] == 20
    assert by_job["1"]["penalized_steps"] == pytest.approx((20 + 1e6) / 2)
    assert by_job["2"]["mean_steps"] == pytest.approx((30 + 30) / 2)
    assert by_job["3"]["status"] == "error" and by_job["4"]["status"] == "incomplete"
    assert by_job["4"]["params"] == {"baseline.eta": "fourier:1"}
    printed = capsys.readouterr().out
    assert "1/2 (50%)" in printed and "best: job 2" in printed
    with open(root / "sweep_ranking.csv") as handle:
        table = list(csv.DictReader(handle))
    assert table[0]["baseline.eta"] == "2" and table[2]["failure_rate"] == "0.5"
    saved = json.loads((root / "sweep_ranking.json").read_text())
    assert saved["swept"] == ["baseline.eta"] and len(saved["jobs"]) == 5
    # ranked by steps alone, the fast job that lost a trial comes first
    rows = sweep.main([str(root), "--last", "2", "--rank", "steps", "--out", str(tmp_path / "r")])
    assert rows[0]["job"].startswith("1-") and (tmp_path / "r.csv").is_file()
    rows = sweep.main([str(root), "--last", "0", "--rank", "penalized"])
    assert rows[0]["job"].startswith("2-") and rows[1]["job"].startswith("0-")


def test_the_best_line_names_only_a_finished_job(tmp_path, capsys):
    """A sweep whose jobs were all stopped (or are still running, or failed) printed
    "best: job N" of a stopped one; the status is run_status's, the one rule."""
    root = tmp_path / "sweep"
    fake_job(root, 0, {"baseline.eta": 0.1}, {0: [50, 40]}, interrupted=True)
    fake_job(root, 1, {"baseline.eta": 1}, {0: [60]}, finished=False)
    fake_job(root, 2, {"baseline.eta": 2}, {0: [5]}, error="diverged: boom")
    # a summary of a divergence without error.txt (a single run the guard stopped)
    fake_job(root, 3, {"baseline.eta": 5}, {0: [9]}, interrupted=True, stopped_by="divergence")
    rows = sweep.main([str(root)])
    assert {r["job"][0]: r["status"] for r in rows} == {
        "0": "incomplete", "1": "incomplete", "2": "error", "3": "error",
    }  # fmt: skip
    printed = capsys.readouterr().out
    assert "best: job" not in printed
    assert "best: none, no job has finished (2 incomplete, 2 error)" in printed
    # a finished job is named again, before the stopped one that ran faster
    fake_job(root, 4, {"baseline.eta": 9}, {0: [70, 70]})
    rows = sweep.main([str(root)])
    assert rows[0]["job"].startswith("4-") and "best: job 4: baseline.eta=9" in (
        capsys.readouterr().out
    )


def test_a_small_sweep_runs_and_is_ranked(tmp_path):
    root = tmp_path / "multirun"
    train(
        "-m", "+experiment=ks_grid_small", "baseline.t=3", "baseline.eta=0.1",
        "baseline.epsilon=0.5", "baseline.basis=identity,fourier:1", "trainer.trials=2",
        "trainer.episodes=2", "trainer.episode_step_cap=null", "trainer.failure_steps=40",
        "hydra/launcher=local", "hydra.launcher.n_jobs=1", f"hydra.sweep.dir={root}",
    )  # fmt: skip
    rows = sweep.main([str(root), "--last", "1"])
    assert len(rows) == 2 and {r["params"]["baseline.basis"] for r in rows} == {
        "identity",
        "fourier:1",
    }
    for row in rows:
        summary = json.loads((Path(row["path"]) / "summary.json").read_text())
        assert row["failed"] == len(summary["failed_trials"])
        assert row["failure_rate"] == len(summary["failed_trials"]) / 2


def test_benchmark_reports_speeds_and_arithmetic():
    report = bench.main(
        ["--trials", "2", "--steps", "3", "--warmup", "1", "--count-steps", "2", "--json"]
    )
    results = report["results"]
    assert set(results) == {"cn", "ks", "nac"}
    for r in results.values():
        assert r["trial_steps_per_s"] > 0 and r["macs_per_step"] > 0
    nac = results["nac"]
    assert nac["system_size"] == 1071
    # the rank-one update of A alone is 1071^2 multiply-adds per step
    assert nac["macs_per_step"] >= 1071**2 and nac["counted_steps"] == 64
    assert nac["update_macs"] > 1071**3
    assert report["ratios"]["nac/cn macs_per_step"] > 1
