"""The sensitivity tables on a tiny made-up multirun, against hand-computed entries."""

from __future__ import annotations

import json

import pytest
import yaml

from coagents.sensitivity import (
    _multiplier_label,
    main,
    place_all,
    read_job,
    reference_leaves,
    setting_rows,
)

LAST = 2  # episodes per trial averaged (the real analysis uses 100)


def config(env_id="LidarRoom-v0", shaping=1.0, features_alpha=(1e-5, 1e-3), **module):
    """A job's .hydra/config.yaml: the leaves the analysis reads (gammas tied as in the sweeps)."""
    values = {"critic.alpha": 0.03, "critic.gamma": 0.97, "agent.alpha": 0.3}
    values |= {"agent.epsilon": 0.01, "primitives.lam": 0.0}
    values |= {k.replace("__", "."): v for k, v in module.items()}
    tied = "${network.nodes.critic.module.gamma}"
    low, high = features_alpha
    nodes = {
        "features": {
            "module": {
                "alpha": {"_target_": "coagents.hyper.LogUniform", "low": low, "high": high},
                "gamma": tied,
            }
        },
        "critic": {"module": {"alpha": values["critic.alpha"], "gamma": values["critic.gamma"]}},
        "agent": {
            "module": {
                "alpha": values["agent.alpha"],
                "epsilon": values["agent.epsilon"],
                "gamma": tied,
            }
        },
        "primitives": {"module": {"lam": values["primitives.lam"], "gamma": tied}},
    }
    return {
        "env": {"id": env_id, "kwargs": {"gamma": shaping, "noise": 0.1}},
        "network": {"nodes": nodes, "output": "action"},
        "trainer": {"episodes": 3, "trial_step_cap": 100, "failure_steps": 1000},
    }


def write_job(path, cfg, trials=None, status=None, error=None):
    """``trials``: {trial: [(steps, speed, straight_steps), ...]}."""
    (path / ".hydra").mkdir(parents=True)
    (path / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if error is not None:
        (path / "error.txt").write_text(error)
        return path
    rows = [
        {"trial": t, "episode": e, "steps": s, "speed": v, "straight_steps": st}
        for t, eps in trials.items()
        for e, (s, v, st) in enumerate(eps)
    ]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    status = status or ["done"] * len(trials)
    (path / "summary.json").write_text(json.dumps({"episodes": 3, "status": status}))
    return path


# trial figures used below (last two episodes of each trial)
REF = {
    0: [(100, 1.0, 9.0), (10, 3.0, 8.0), (12, 3.2, 8.0)],
    1: [(50, 1.5, 9.0), (14, 2.9, 8.0), (16, 3.1, 6.0)],
}
GOOD = {
    0: [(90, 1.0, 8.0), (12, 3.2, 8.0), (12, 3.2, 8.0)],
    1: [(80, 1.0, 8.0), (12, 3.0, 8.0), (12, 3.0, 8.0)],
}
SLOW_GOAL = {
    0: [(90, 1.0, 8.0), (25, 3.0, 8.0), (25, 3.0, 8.0)],
    1: [(80, 1.0, 8.0), (25, 3.0, 8.0), (25, 3.0, 8.0)],
}
SLOW_MOVE = {
    0: [(90, 1.0, 8.0), (12, 2.5, 8.0), (12, 2.5, 8.0)],
    1: [(80, 1.0, 8.0), (12, 2.5, 8.0), (12, 2.5, 8.0)],
}


@pytest.fixture
def sweep(tmp_path):
    root = tmp_path / "multirun"
    write_job(root / "ref" / "0-env=lidar_room", config(), REF)
    write_job(root / "a" / "0", config(agent__alpha=0.6), SLOW_GOAL)  # x 2
    write_job(root / "g" / "0", config(critic__gamma=0.94), GOOD)  # all four gammas, x 2 on 1 - g
    write_job(root / "r" / "0", config(features_alpha=(2e-5, 2e-3)), SLOW_MOVE)  # range x 2
    # trial 1 stopped by its 100-step cap in its third episode, its figures otherwise good
    capped = {0: GOOD[0], 1: [(76, 1.0, 8.0), (12, 3.2, 8.0)]}
    write_job(root / "c" / "0", config(critic__alpha=0.12), capped, status=["done", "step_cap"])
    write_job(root / "s" / "0", config(shaping=0.97), GOOD)  # no multiplier (reference 1)
    write_job(root / "e" / "0", config(agent__epsilon=0.04), error="diverged: node 'agent' ...")
    mod = "LidarRoomModified-v0"
    write_job(root / "ref" / "1-env=lidar_room_modified", config(mod), GOOD)
    write_job(root / "p" / "1", config(mod, primitives__lam=0.5), GOOD)  # x 1/2 on 1 - lam
    return root


def settings_by_parameter(root):
    from coagents.sensitivity import find_jobs

    jobs = [
        read_job(p, LAST)
        for p in find_jobs(root)
        if "modified" not in str(p) and "/p/" not in str(p)
    ]
    return {s.parameter: s for s in place_all(jobs)}


def test_a_settings_figures_are_step_weighted_per_trial_then_averaged(sweep):
    job = read_job(sweep / "ref" / "0-env=lidar_room", LAST)
    trial0 = (10 * 3.0 + 12 * 3.2) / 22  # 3.109091
    trial1 = (14 * 2.9 + 16 * 3.1) / 30  # 3.006667
    assert job.speed == pytest.approx((trial0 + trial1) / 2)  # 3.057879
    assert job.speed_sem == pytest.approx(abs(trial0 - trial1) / 2)
    assert job.steps == pytest.approx((11 + 15) / 2)  # 13
    assert job.straight == pytest.approx((8 + 8 + 8 + 6) / 4)  # 7.5
    assert job.ratio == pytest.approx(13 / 7.5)  # 1.733: within 2.5x
    assert job.complete and job.meets_speed() and job.meets_steps()  # 3.058 >= 2.91


def test_each_job_is_placed_on_its_parameter_with_its_multiplier(sweep):
    found = settings_by_parameter(sweep)
    assert found["reference"].multiplier == 1.0
    assert found["agent alpha"].multiplier == pytest.approx(2.0)  # 0.6 / 0.3
    # the critic's gamma moves the three tied to it: one parameter, x (1 - 0.94) / (1 - 0.97)
    gamma = found["gamma (agent, critic, features, primitives)"]
    assert gamma.multiplier == pytest.approx(2.0)
    assert gamma.value == "0.94"
    # both ends of the range doubled: the geometric mean's multiplier
    rng = found["features alpha range"]
    assert (rng.multiplier, rng.note) == (pytest.approx(2.0), "both ends")
    assert found["critic alpha"].multiplier == pytest.approx(4.0)
    assert found["shaping gamma"].multiplier is None  # 1 - 1 = 0: no multiplier
    assert found["agent epsilon"].multiplier == pytest.approx(4.0)  # the failed job is placed too


def test_a_capped_trial_counts_its_censored_episode_and_misses_both_targets(sweep):
    job = read_job(sweep / "c" / "0", LAST)
    # trial 1 finished 76 + 12 steps; its cap is 100, so the censored episode had 12
    assert job.censored == 1
    assert job.steps == pytest.approx((12 + (12 + 12) / 2) / 2)  # trial means 12 and 12
    # the censored episode has no speed: trial 1's speed is its one finished last episode's
    assert job.speed == pytest.approx((3.2 + 3.2) / 2)
    assert job.straight == pytest.approx(8.0)  # the rebuilt row has no straight-line steps
    # 3.2 >= 2.91 and 12 / 8 = 1.5 <= 2.5, but a capped trial misses both targets
    assert (job.complete, job.meets_speed(), job.meets_steps()) == (False, False, False)


def test_a_trial_flagged_censored_by_the_trainer_is_not_rebuilt(tmp_path):
    # a trial failed by the failure rule (1000 steps) in its second episode; the trainer
    # wrote that episode as a censored row
    path = write_job(tmp_path / "j", config(), {0: [(40, 1.0, 8.0)]}, status=["failed"])
    with open(path / "metrics.jsonl", "a") as handle:
        row = {"trial": 0, "episode": 1, "steps": 1000, "speed": 2.0, "straight_steps": 8.0}
        handle.write(json.dumps(row | {"censored": True}) + "\n")
    job = read_job(path, LAST)
    assert job.censored == 1
    assert job.steps == pytest.approx(520.0)  # (40 + 1000) / 2, no rebuilt third episode
    assert job.speed == pytest.approx((40 * 1.0 + 1000 * 2.0) / 1040)


def test_the_count_table_and_every_setting_by_hand(sweep, tmp_path):
    out = tmp_path / "out"
    text = main([str(sweep), "--reference", str(sweep / "ref"), "--out", str(out), "--last", "2"])
    # original task, six varied settings:
    #   agent alpha x2: speed 3.0 >= 2.91, ratio 25/8 = 3.1 > 2.5   -> speed only
    #   gamma x2: speed 3.1, ratio 12/8 = 1.5                      -> both
    #   features alpha range x2: speed 2.5 < 2.91, ratio 1.5       -> steps only
    #   critic alpha x4: a capped trial                            -> neither, incomplete
    #   shaping gamma 0.97: as gamma                               -> both
    #   agent epsilon x4: the job diverged                         -> neither, incomplete
    assert "| original | agent alpha | 1 | 1 | 0 | 0 | 0 |" in text
    assert "| original | gamma (agent, critic, features, primitives) | 1 | 1 | 1 | 1 | 0 |" in text
    assert "| original | features alpha range | 1 | 0 | 1 | 0 | 0 |" in text
    assert "| original | critic alpha | 1 | 0 | 0 | 0 | 1 |" in text
    assert "| original | agent epsilon | 1 | 0 | 0 | 0 | 1 |" in text
    assert "| original | **all** | 6 | 3 | 3 | 2 | 2 |" in text
    # modified task: primitives lambda 0.5 = x 1/2 on 1 - lambda; speed 3.1 >= 3.03
    assert "| modified | primitives lam | 1 | 1 | 1 | 1 | 0 |" in text
    assert "| modified | primitives lam | 0.5 | 0.5 |" in text
    assert (
        "| original | reference | - | 1 | 3.06 ± 0.05 | - | 13.0 ± 2.0 | 1.73 | 2 / 2 | 0 |" in text
    )
    assert "| original | agent epsilon | 0.04 | 4 | - | - | - | - | diverged |" in text
    assert "| original | shaping gamma | 0.97 | no multiplier (reference 1) | 3.10 ± 0.10 |" in text
    assert (out / "sensitivity_original.png").stat().st_size > 0
    assert (out / "sensitivity_modified.png").stat().st_size > 0
    record = json.loads((out / "sensitivity.json").read_text())
    assert len(record["settings"]) == 9


def test_untuned_runs_are_reported_apart_from_the_sweep(sweep, tmp_path):
    untuned = config(agent__alpha=0.1, critic__alpha=0.1, critic__gamma=0.99)
    write_job(sweep / "untuned" / "0-env=lidar_room", untuned, SLOW_MOVE)
    text = main(
        [str(sweep), "--reference", str(sweep / "ref"), "--untuned", str(sweep / "untuned")]
        + ["--out", str(tmp_path / "out"), "--last", "2"]
    )
    assert "| original | untuned starting point | - | - | 2.50 | - | 12.0 | 1.50 | 2 / 2 |" in text
    assert "| original | **all** | 6 |" in text  # not counted as a setting


def test_the_reference_is_the_most_common_configuration_when_not_given(sweep):
    from coagents.sensitivity import find_jobs

    jobs = [read_job(p, LAST) for p in find_jobs(sweep) if "modified" not in str(p)]
    jobs = [j for j in jobs if "/p/" not in j.path]
    ref = reference_leaves(jobs)
    assert ref["network.nodes.agent.module.alpha"] == 0.3
    assert ref["network.nodes.features.module.gamma"] == 0.97  # resolved interpolation


def test_an_ambiguous_reference_or_a_two_parameter_job_is_a_clear_error(sweep, tmp_path, capsys):
    # the modified task has two jobs that differ: without --reference no reference can be told
    with pytest.raises(SystemExit):
        main([str(sweep), "--out", str(tmp_path / "out")])
    assert "network.nodes.primitives.module.lam" in capsys.readouterr().err
    write_job(sweep / "x" / "0", config(agent__alpha=0.6, critic__alpha=0.12), GOOD)
    with pytest.raises(SystemExit):
        main([str(sweep), "--reference", str(sweep / "ref"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert "network.nodes.agent.module.alpha" in err and "network.nodes.critic.module.alpha" in err


def test_a_directory_without_runs_is_rejected_before_any_output(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main([str(tmp_path / "empty"), "--out", str(tmp_path / "out")])
    assert "no run directories" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_figures_multiplier_ticks_read_as_the_configs_name_them():
    labels = [_multiplier_label(m) for m in (0.25, 0.5, 1 / 3, 1.0, 2.0, 5.0, 100.0, 0.3)]
    assert labels == ["1/4", "1/2", "1/3", "1", "2", "5", "100", "0.3"]


def test_a_job_that_failed_otherwise_is_named_a_failed_job_not_a_divergence(tmp_path):
    write_job(tmp_path / "ref", config(), REF)
    write_job(tmp_path / "bad", config(agent__alpha=0.6), error="RuntimeError: out of memory")
    jobs = [read_job(tmp_path / name) for name in ("ref", "bad")]
    text = setting_rows(place_all(jobs, [jobs[0]]))
    assert "| original | agent alpha | 0.6 | 2 | - | - | - | - | job failed |" in text
