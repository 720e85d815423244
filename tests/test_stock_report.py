"""``python -m coagents.stock_report``: the stock-task table and curves from run directories."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from coagents import stock_report
from tests.figure_checks import assert_drawn_png


def fake_run(
    path: Path,
    env_id: str,
    rounds: dict[int, dict[int, list[float]]],
    *,
    random: bool = False,
    seed: int = 1,
    budget: int = 1000,
    summary_mean: float | None = None,
) -> Path:
    """A finished run directory: config, overrides, summary and evaluation rounds
    (``{round: {trial: [returns]}}``, round ``k`` at global step ``100 (k + 1)``)."""
    (path / ".hydra").mkdir(parents=True)
    (path / "eval").mkdir()
    trials = len(next(iter(rounds.values())))
    learner = (
        {"baseline": {"_target_": "coagents.baselines.RandomPolicy"}}
        if random
        else {"network": {"_target_": "coagents.generic.GenericNetwork"}, "baseline": None}
    )
    cfg = {"env": {"id": env_id}, "seed": seed, "trainer": {"trials": trials,
           "trial_step_cap": budget}, **learner}  # fmt: skip
    (path / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    overrides = ["+experiment=stock_x", "hydra.run.dir=/somewhere", "logger.progress=false"]
    if random:
        overrides.insert(1, "baseline=random")
    (path / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    lines = []
    for k, per_trial in rounds.items():
        for trial, returns in per_trial.items():
            for e, ret in enumerate(returns):
                row = {"round": k, "trial": trial, "episode": e, "return": ret,
                       "global_step": 100 * (k + 1)}  # fmt: skip
                lines.append(json.dumps(row))
    (path / "eval" / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    last = rounds[max(rounds)]
    means = [sum(v) / len(v) for v in last.values()]
    mean = sum(means) / len(means) if summary_mean is None else summary_mean
    summary = {"interrupted": False, "final_eval": {"return_mean": mean}}
    (path / "summary.json").write_text(json.dumps(summary))
    return path


def test_the_final_round_gives_mean_and_standard_error_over_trials(tmp_path):
    # trial means in the last round: 10, 20, 30 -> mean 20, sd 10, s.e. 10 / sqrt(3)
    run = fake_run(
        tmp_path / "a", "CartPole-v1",
        {0: {0: [1.0, 3.0], 1: [2.0, 2.0], 2: [0.0, 0.0]},
         1: {0: [5.0, 15.0], 1: [20.0, 20.0], 2: [30.0, 30.0]}},
    )  # fmt: skip
    r = stock_report.read_run(run)
    assert (r.env_id, r.learner, r.seed, r.trials, r.budget) == (
        "CartPole-v1", "GenericNetwork", 1, 3, 1000,
    )  # fmt: skip
    assert [s for s, _ in r.rounds] == [100, 200]
    assert r.final.tolist() == [10.0, 20.0, 30.0]
    assert r.mean == 20.0 and r.sem == pytest.approx(10 / math.sqrt(3))
    assert r.command == "python train.py +experiment=stock_x"


def test_the_table_pairs_each_task_with_its_random_policy_in_the_readme_order(tmp_path):
    two = {0: {0: [-100.0], 1: [-120.0]}}
    runs = [
        stock_report.read_run(fake_run(tmp_path / "p", "Pendulum-v1", two)),
        stock_report.read_run(
            fake_run(tmp_path / "c", "CartPole-v1", {0: {0: [500.0], 1: [400.0]}})
        ),
        stock_report.read_run(
            fake_run(tmp_path / "cr", "CartPole-v1", {0: {0: [20.0], 1: [24.0]}}, random=True)
        ),
    ]
    tasks = stock_report.pair_runs(runs)
    assert list(tasks) == ["CartPole-v1", "Pendulum-v1"]
    text = stock_report.table(tasks)
    lines = text.splitlines()
    assert lines[2].startswith("| CartPole-v1 | 1,000 | 2 | 450 ± 50 | 22 ± 2 | 1 |")
    assert "`python train.py +experiment=stock_x baseline=random`" in lines[2]
    assert lines[3].startswith("| Pendulum-v1 | 1,000 | 2 | -110 ± 10 | – | 1 |")
    numbers = stock_report.results(tasks)
    assert numbers["CartPole-v1"]["random"]["per_trial"] == [20.0, 24.0]
    with pytest.raises(ValueError, match="two learner runs for CartPole-v1"):
        stock_report.pair_runs([runs[1], runs[1]])


def test_the_command_writes_table_numbers_and_a_drawn_figure(tmp_path):
    rounds = {k: {0: [10.0 * k], 1: [10.0 * k + 4]} for k in range(4)}
    a = fake_run(tmp_path / "a", "Acrobot-v1", rounds)
    b = fake_run(tmp_path / "b", "Acrobot-v1", {0: {0: [-500.0], 1: [-498.0]}}, random=True)
    out = tmp_path / "out"
    numbers = stock_report.main([str(a), str(b), "--out", str(out)])
    assert numbers["Acrobot-v1"]["learner"]["mean"] == 32.0
    assert (out / "table.md").read_text().count("| Acrobot-v1 |") == 1
    assert json.loads((out / "results.json").read_text()) == numbers
    assert_drawn_png(out / "learning_curves.png")


def test_runs_that_cannot_be_reported_are_refused_naming_the_file(tmp_path):
    with pytest.raises(ValueError, match="not a run directory"):
        stock_report.read_run(tmp_path)
    run = fake_run(tmp_path / "r", "CartPole-v1", {0: {0: [1.0], 1: [3.0]}}, summary_mean=7.0)
    with pytest.raises(ValueError, match="summary.json's final_eval \\(7.0\\) is not the mean"):
        stock_report.read_run(run)
    (run / "eval" / "metrics.jsonl").unlink()
    with pytest.raises(ValueError, match="no evaluation rounds"):
        stock_report.read_run(run)
    (run / "summary.json").write_text(json.dumps({"interrupted": True}))
    with pytest.raises(ValueError, match="interrupted"):
        stock_report.read_run(run)
    with pytest.raises(SystemExit) as info:
        stock_report.main([str(tmp_path), "--out", str(tmp_path / "o")])
    assert info.value.code == 2


def test_numbers_are_given_to_the_standard_errors_first_digit(tmp_path):
    def shown(final):
        rounds = {0: {i: [v] for i, v in enumerate(final)}}
        run = stock_report.read_run(fake_run(tmp_path / str(len(list(tmp_path.iterdir()))),
                                             "X-v0", rounds))  # fmt: skip
        return stock_report.fmt(run)

    assert shown([94.5, 95.0]) == "94.8 ± 0.2"  # s.e. 0.25
    assert shown([500.0, 500.0]) == "500 ± 0"
    assert shown([-150.0, -130.0]) == "-140 ± 10"
    assert shown([1.0, 1.02]) == "1.01 ± 0.01"
