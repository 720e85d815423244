"""The results table's figures, against hand-computed values on a made-up run."""

from __future__ import annotations

import json
import math

import pytest

from coagents.report import main, run_numbers, table
from tests.helpers import DAMAGED_TABLES


def write_run(path, episodes):
    """``episodes``: {trial: [(steps, speed, straight_steps), ...]}."""
    path.mkdir()
    rows = [
        {"trial": t, "episode": e, "steps": s, "speed": v, "straight_steps": st}
        for t, eps in episodes.items()
        for e, (s, v, st) in enumerate(eps)
    ]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    summary = {"failed_trials": [], "step_capped_trials": [1], "wall_seconds": 120.0}
    (path / "summary.json").write_text(json.dumps(summary))
    return path


def test_speed_is_step_weighted_per_trial_then_averaged(tmp_path):
    run = write_run(
        tmp_path / "cn",
        {
            0: [(100, 1.0, 9.0), (10, 3.0, 5.0), (30, 2.0, 7.0)],
            1: [(20, 2.5, 6.0), (20, 3.5, 8.0)],
        },
    )
    n = run_numbers(run, count=2)  # the last two episodes of each trial
    trial0 = (10 * 3.0 + 30 * 2.0) / 40  # 2.25
    trial1 = (20 * 2.5 + 20 * 3.5) / 40  # 3.0
    assert n["speed"] == pytest.approx((trial0 + trial1) / 2)
    assert n["speed_sem"] == pytest.approx(abs(trial0 - trial1) / 2)  # s.e. of two values
    assert n["speed_per_episode"] == pytest.approx((3.0 + 2.0 + 2.5 + 3.5) / 4)
    assert n["steps_last"] == pytest.approx((20 + 20) / 2)  # trial means 20 and 20
    assert n["straight_last"] == pytest.approx((5 + 7 + 6 + 8) / 4)
    assert (n["episodes"], n["episodes_min"], n["step_capped"]) == (3, 2, [1])
    assert n["steps_per_trial"] == pytest.approx((140 + 40) / 2)


def test_table_reports_the_control_ratio_and_the_papers_figures(tmp_path):
    cn = run_numbers(write_run(tmp_path / "cn", {0: [(10, 3.0, 5.0)], 1: [(30, 2.8, 5.0)]}))
    coin = run_numbers(write_run(tmp_path / "coin", {0: [(1000, 0.9, 5.0)], 1: [(2000, 0.8, 5.0)]}))
    text = table({"CN": cn, "random features (coin)": coin})
    assert "| 2.91 |" in text  # the paper's speed next to CN's
    assert "75.0x the coagent network's" in text  # 1500 / 20
    assert "2.0 min" in text
    assert math.isclose(cn["steps_last"], 20.0)


def test_command_rejects_a_directory_without_metrics(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main(["--original", str(tmp_path / "empty"), "--out", str(tmp_path / "out")])
    assert "no metrics.jsonl" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_censored_episodes_count_in_the_last_100_and_are_said(tmp_path):
    """Trial 1 stops with a 500-step episode in progress: it is its last episode."""
    run = write_run(tmp_path / "coin", {0: [(10, 1.0, 5.0), (30, 1.0, 5.0)], 1: [(20, 1.0, 5.0)]})
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    rows.append(
        {"trial": 1, "episode": 1, "steps": 500, "speed": 2.0, "straight_steps": 9.0,
         "censored": True, "moved_speed": 1.0}
    )  # fmt: skip
    for r in rows[:-1]:
        r["moved_speed"] = 0.5
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    n = run_numbers(run, count=2)
    assert n["steps_last"] == pytest.approx(((10 + 30) / 2 + (20 + 500) / 2) / 2)  # 140
    assert (n["censored_last"], n["censored"]) == (1, 1)
    assert (n["episodes"], n["episodes_min"]) == (2, 1)  # finished episodes only
    trial1 = (20 * 1.0 + 500 * 2.0) / 520
    assert n["speed"] == pytest.approx((1.0 + trial1) / 2)
    assert n["moved_speed"] == pytest.approx((0.5 + (20 * 0.5 + 500 * 1.0) / 520) / 2)
    text = table({"random features (coin)": n})
    assert "| 1 / 1 |" in text and "lower bounds" in text


def test_table_heads_say_which_speed_is_which(tmp_path):
    run = write_run(tmp_path / "cn", {0: [(10, 3.0, 5.0)], 1: [(30, 2.8, 5.0)]})
    summary = json.loads((run / "summary.json").read_text())
    summary["primitive_speeds"] = [[1.0, 3.0], [2.0, 2.0]]
    (run / "summary.json").write_text(json.dumps(summary))
    n = run_numbers(run)
    assert n["primitive_speed_mean"] == pytest.approx(2.0)  # unweighted over primitives
    head = table({"CN": n}).splitlines()[0]
    for words in ("commanded speed (usage-weighted)", "speed moved", "primitive speed, unweighted"):
        assert words in head
    from coagents import report

    assert "actually moved at" not in report.__doc__.split("**speed moved**")[0]


# -- runs that cannot be reported: one line naming the argument, nothing written ------------------
def _one_line(capsys, info, code):
    assert info.value.code == code
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err)
    return err[-1]


@pytest.mark.parametrize(
    "content, says",
    [("", "has no finished episode yet"), *DAMAGED_TABLES],
)
def test_an_empty_or_damaged_table_is_one_line_naming_it(tmp_path, capsys, content, says):
    run = tmp_path / "cn"
    run.mkdir()
    (run / "metrics.jsonl").write_text(content)
    with pytest.raises(SystemExit) as info:
        main(["--original", str(run), "--out", str(tmp_path / "out")])
    line = _one_line(capsys, info, 2)
    assert line.startswith(f"python -m coagents.report: error: CN: {run / 'metrics.jsonl'}")
    assert says in line
    assert not (tmp_path / "out").exists()


def test_a_damaged_checkpoint_or_an_unwritable_output_is_one_line(tmp_path, capsys):
    run = write_run(tmp_path / "cn", {0: [(40, 1.0, 10), (30, 2.0, 10)]})
    (run / "task.json").write_text(json.dumps({"task": "lidar_room", "goal": True}))
    (run / "checkpoint.pt").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(SystemExit) as info:
        main(["--original", str(run), "--out", str(tmp_path / "out")])
    assert _one_line(capsys, info, 2).startswith(f"[report] {run / 'checkpoint.pt'} is damaged")
    (run / "checkpoint.pt").unlink()
    blocked = tmp_path / "file"
    blocked.write_text("not a directory\n")
    with pytest.raises(SystemExit) as info:
        main(["--original", str(run), "--out", str(blocked / "out")])
    assert _one_line(capsys, info, 4).startswith(f"[report] cannot write {blocked / 'out'}")
    assert blocked.read_text() == "not a directory\n"


def test_a_run_file_that_is_not_data_is_one_line_in_every_report_and_runs_nothing(tmp_path, capsys):
    """A shared run directory whose config holds a ``!!python`` tag, or whose
    summary is not JSON: each command names the file in one line (exit 2), no code runs."""
    from coagents import plot, sensitivity, stock_report

    marker = tmp_path / "PWNED"
    run = write_run(tmp_path / "cn", {0: [(40, 1.0, 10), (30, 2.0, 10)]})
    (run / ".hydra").mkdir()
    config = run / ".hydra" / "config.yaml"
    config.write_text(f'env:\n  id: !!python/object/apply:os.system ["touch {marker}"]\n')
    (run / ".hydra" / "overrides.yaml").write_text("- seed=0\n")
    (run / "summary.json").write_text("{not json")
    for command, argv in [
        (plot.main, [str(run), "--out", str(tmp_path / "a")]),
        (sensitivity.main, [str(run), "--out", str(tmp_path / "b")]),
        (stock_report.main, [str(run), "--out", str(tmp_path / "c")]),
        (main, ["--original", str(run), "--out", str(tmp_path / "d")]),
    ]:
        with pytest.raises(SystemExit) as info:
            command(argv)
        line = _one_line(capsys, info, 2)
        # (the report and the sensitivity tables ask first whether the run is complete)
        assert f"{config} is not a readable YAML file" in line or (
            command in (main, sensitivity.main)
            and f"{run / 'summary.json'} is not a readable JSON file" in line
        ), line
    assert not marker.exists()
