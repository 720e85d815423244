"""Results across runs take complete runs only (coagents.run_dir.run_status): a sweep's
jobs that failed, diverged, were stopped or have not finished are left out of its plot
and its sensitivity tables and counted there; a run named to a report that is not
complete is refused or marked. Real runs of the trainer (CartPole, a few episodes)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf

from coagents import plot, report, sensitivity, stock_report
from coagents.metrics import MetricsTable, read_metrics
from coagents.plot import PlotError, episode_matrix, mean_and_sem, sweep_curves
from coagents.run_dir import run_status, write_resumed_config
from tests.helpers import ROOT, train
from tests.test_sensitivity import GOOD, REF, config, write_job

QUICK = ["env=cartpole", "logger.progress=false", "trainer.trials=1"]


def jobs_of(sweep):
    return sorted((p for p in sweep.iterdir() if p.is_dir()), key=lambda p: int(p.name[0]))


@pytest.fixture(scope="module")
def stopped_sweep(tmp_path_factory):
    """Three seeds stopped after 2 of 4 episodes; seeds 0 and 1 resumed to the end (seed
    0 after a failure that left error.txt, as a full disk does); seed 2 left stopped."""
    sweep = tmp_path_factory.mktemp("stopped") / "sweep"
    train("-m", *QUICK, "trainer.episodes=4", "seed=0,1,2", "trainer.stop_after_episodes=2",
          f"hydra.sweep.dir={sweep}")  # fmt: skip
    jobs = jobs_of(sweep)
    (jobs[0] / "error.txt").write_text("cannot write metrics.jsonl: No space left on device\n")
    for job in jobs[:2]:
        train(f"trainer.resume={job}")
    return sweep


def test_a_sweeps_curve_averages_its_complete_jobs_only_and_counts_the_others(
    stopped_sweep, tmp_path, capsys
):
    jobs = jobs_of(stopped_sweep)
    assert [run_status(job).state for job in jobs] == ["complete", "complete", "stopped"]
    # the resume set the failure it recovered from aside: kept, no longer the job's status
    assert not (jobs[0] / "error.txt").exists()
    assert "No space left" in (jobs[0] / "error.before_resume.txt").read_text()
    per_seed = [mean_and_sem(episode_matrix(read_metrics(job)))[0] for job in jobs]
    (curve,) = sweep_curves(stopped_sweep, "steps")
    np.testing.assert_allclose(curve.mean, np.mean(per_seed[:2], axis=0))
    # (the stopped seed's two episodes would have moved the mean)
    assert not np.allclose(curve.mean[:2], np.mean([m[:2] for m in per_seed], axis=0))
    assert (curve.n, curve.n_min, curve.unit, curve.excluded) == (2, 2, "seeds", 1)
    assert curve.legend().endswith("(n = 2 seeds; 1 job excluded)")
    written = plot.main([str(stopped_sweep), "--out", str(tmp_path), "--metric", "steps"])
    assert [p.name for p in written] == ["episode_length.png"]
    (note,) = capsys.readouterr().err.splitlines()
    assert note.startswith("[plot] sweep: 1 of 3 jobs not complete, excluded: 2-")
    assert "stopped (stopped by stop_after_episodes after 2 of 4 episodes per trial" in note


def test_a_sweep_with_no_complete_job_is_an_error_naming_it(stopped_sweep, tmp_path, capsys):
    sweep = tmp_path / "sweep"
    shutil.copytree(stopped_sweep, sweep)
    jobs = jobs_of(sweep)
    for job in jobs[:2]:  # both resumed jobs, extended by a resume that has not finished
        cfg = OmegaConf.load(job / ".hydra" / "config.yaml")
        cfg.trainer.episodes = 6
        write_resumed_config(job, cfg)  # what train.py writes as such a resume starts
    assert [run_status(job).state for job in jobs] == ["unfinished"] * 2 + ["stopped"]
    assert "extend it to 6 episodes" in run_status(jobs[0]).detail
    with pytest.raises(PlotError, match=f"^{sweep}: none of its 3 jobs is complete"):
        sweep_curves(sweep, "steps")
    with pytest.raises(SystemExit) as info:
        plot.main([str(sweep), "--out", str(tmp_path / "out")])
    assert info.value.code == 2
    assert f"[plot] {sweep}: none of its 3 jobs is complete" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_seeds_whose_saved_configs_differ_are_not_averaged(stopped_sweep, tmp_path):
    sweep = tmp_path / "sweep"
    shutil.copytree(stopped_sweep, sweep)
    job = jobs_of(sweep)[1]
    path = job / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(path.read_text())
    cfg["network"]["agent"]["alpha"] = 0.5  # a run of another config in the sweep's folder
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(PlotError, match="saved configs differ in network.agent.alpha"):
        sweep_curves(sweep, "steps")


def test_a_sweep_run_again_into_its_directory_leaves_the_finished_runs_finished(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", *QUICK, "trainer.episodes=2", "seed=0,1", f"hydra.sweep.dir={sweep}"]
    train(*args)
    again = train(*args, check=False)
    assert again.returncode == 1  # nothing ran: this sweep failed
    assert "[sweep] 2 of 2 jobs failed:" in again.stderr and "already holds a run" in again.stderr
    for job in jobs_of(sweep):
        assert not (job / "error.txt").exists()
        assert "already holds a run" in (job / "refused.txt").read_text()
        assert run_status(job).complete  # the earlier run, as every tool reads it


def killed_mid_sweep(sweep):
    """A sweep whose second job (seed 1) is killed (SIGKILL) once it has written rows."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [*QUICK, "trainer.episode_step_cap=20", "seed=0", "trainer.episodes=3,100000"]
    args.append(f"hydra.sweep.dir={sweep}")
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), "-m", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline:
            table = list(sweep.glob("1-*/metrics.jsonl"))
            if table and table[0].read_text().count("\n") >= 3:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("the second job wrote no rows")
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    return jobs_of(sweep)


def test_a_killed_job_is_left_out_of_the_plot_and_refused_by_the_report(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    done, killed = killed_mid_sweep(sweep)
    assert run_status(done).complete
    assert str(run_status(killed)) == ("unfinished (no summary.json yet: still running, or killed)")
    curves = plot.curves_for([sweep], None, "steps")
    assert [(c.label, c.excluded) for c in curves] == [
        ("env=cartpole, trainer.episode_step_cap=20, trainer.episodes=3, trainer.trials=1 "
         "(one seed)", 0)
    ]  # fmt: skip
    # named on the command line, it is drawn as it is, its state in the legend
    (curve,) = plot.curves_for([killed], ["long"], "steps")
    assert curve.label == "long [unfinished]"
    # a report of it is refused, naming it, before anything is written
    out = tmp_path / "report"
    with pytest.raises(SystemExit) as info:
        report.main(["--original", str(killed), "--modified", str(done), "--out", str(out)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"1 of 2 runs are not complete: CN: {killed} is unfinished (no summary.json" in err
    assert "--allow-incomplete" in err and not out.exists()
    # or reported with its row marked and counted under the table
    argv = ["--original", str(killed), "--modified", str(done), "--out", str(out)]
    text = report.main([*argv, "--allow-incomplete"])
    assert "\n| CN [unfinished] | 1 x " in text and "\n| CN' (modified) | 1 x 3 |" in text
    assert "Not complete: 1 of 2 runs (their rows are marked; " in text
    numbers = json.loads((out / "results.json").read_text())
    assert numbers["CN"]["incomplete"] == "unfinished"
    assert "incomplete" not in numbers["CN' (modified)"]


@pytest.fixture(scope="module")
def diverged_run(tmp_path_factory):
    """A single run stopped by the divergence guard after its first episodes (an agent
    step size far too large without step normalisation; seed 0 diverges at step 25)."""
    run = tmp_path_factory.mktemp("diverged") / "run"
    result = train(
        "env=cartpole", "logger.progress=false", "trainer.trials=2", "trainer.episodes=20",
        "network.agent.alpha=0.5", "network.agent.normalize_step=false",
        f"hydra.run.dir={run}", check=False,
    )  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert read_metrics(run), "the run should have finished an episode before diverging"
    return run


def test_a_diverged_run_is_named_diverged_by_every_tool(diverged_run, tmp_path, capsys):
    status = run_status(diverged_run)
    assert status.state == "diverged" and "non-finite TD error" in status.detail
    with pytest.raises(SystemExit):
        report.main(["--original", str(diverged_run), "--out", str(tmp_path / "r")])
    assert f"CN: {diverged_run} is diverged (diverged: node 'agent'" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"the run is diverged \(diverged: node 'agent'"):
        stock_report.read_run(diverged_run)  # (it said: interrupted, resume it first)
    (curve,) = plot.curves_for([diverged_run], None, "steps")
    assert curve.label == "run [diverged]"


def test_a_named_run_with_an_empty_table_is_an_error_naming_it(diverged_run, tmp_path, capsys):
    empty = tmp_path / "empty"
    MetricsTable(empty).close()  # a run that has not finished an episode yet
    with pytest.raises(SystemExit) as info:
        plot.main([str(diverged_run), str(empty), "--out", str(tmp_path / "out")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"[plot] {empty / 'metrics.jsonl'} has no finished episode yet" in err


def test_a_damaged_table_of_a_complete_sweep_job_is_an_error_naming_it(
    stopped_sweep, tmp_path, capsys
):
    """Already so before: pinned."""
    sweep = tmp_path / "sweep"
    shutil.copytree(stopped_sweep, sweep)
    table = jobs_of(sweep)[1] / "metrics.jsonl"
    table.write_text(table.read_text() + "{not a row\n")
    with pytest.raises(SystemExit) as info:
        plot.main([str(sweep), "--out", str(tmp_path / "out")])
    assert info.value.code == 2
    assert f"[plot] {table}, line 5: not a metrics row" in capsys.readouterr().err


# -- the sensitivity tables ---------------------------------------------------------------------
def stopped_summary(path, by="SIGTERM"):
    """The summary.json the trainer writes for a run stopped on request after 2 episodes."""
    summary = {"episodes": 3, "status": ["running", "running"], "episodes_done": [2, 2]}
    (path / "summary.json").write_text(
        json.dumps(summary | {"interrupted": True, "stopped_by": by})
    )


def test_sensitivity_counts_complete_and_diverged_jobs_and_lists_the_others(tmp_path):
    root = tmp_path / "multirun"
    write_job(root / "0", config(), REF)
    write_job(root / "1", config(agent__alpha=0.6), GOOD)
    write_job(root / "2", config(agent__alpha=1.2), error="diverged: node 'agent' ...")
    stopped_summary(write_job(root / "3", config(agent__alpha=0.15), GOOD))
    (write_job(root / "4", config(agent__alpha=0.075), GOOD) / "summary.json").unlink()
    write_job(root / "5", config(agent__alpha=2.4), error="failed: RuntimeError: out of memory")
    out = tmp_path / "out"
    argv = [str(root), "--reference", str(root / "0"), "--out", str(out), "--last", "2"]
    text = sensitivity.main(argv)
    # x 2 meets both, x 4 diverged (a result: it misses both); x 1/2, x 1/4, x 8 have none
    assert "| original | agent alpha | 2 | 1 | 1 | 1 | 1 |" in text
    assert "| original | agent alpha | 1.2 | 4 | - | - | - | - | diverged |" in text
    assert "0.15" not in text.split("Not counted")[0]
    assert "Not counted: 3 of 6 jobs have no result (not complete, not diverged):" in text
    assert f"- {root / '3'}: stopped (stopped by SIGTERM after 2 of 3 episodes" in text
    assert f"- {root / '4'}: unfinished (no summary.json yet: still running, or killed)" in text
    assert f"- {root / '5'}: failed (failed: RuntimeError: out of memory)" in text
    record = json.loads((out / "sensitivity.json").read_text())
    assert [e["state"] for e in record["excluded"]] == ["stopped", "unfinished", "failed"]
    assert len(record["settings"]) == 3


def test_sensitivity_without_a_job_with_a_result_is_an_error_naming_the_directory(tmp_path, capsys):
    root = tmp_path / "multirun"
    stopped_summary(write_job(root / "0", config(), REF))
    out = tmp_path / "out"
    with pytest.raises(SystemExit):
        sensitivity.main([str(root), "--out", str(out)])
    err = capsys.readouterr().err
    assert f"error: {root}: none of the 1 jobs has a result (complete, or diverged): " in err
    assert not out.exists()
    write_job(root / "1", config(agent__alpha=0.6), GOOD)
    with pytest.raises(SystemExit):
        sensitivity.main([str(root), "--reference", str(root / "0"), "--out", str(out)])
    assert f"--reference {root / '0'}: the run is stopped (" in capsys.readouterr().err
