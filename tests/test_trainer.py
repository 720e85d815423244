"""The env-agnostic trainer: task metrics, censored episodes, evaluation, the divergence
guard, stopping, extending and the TensorBoard dashboard, against hand-computed values."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import coagents.trainer as trainer_module
from coagents.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_atomic
from coagents.logger import padded
from coagents.metrics import read_metrics
from coagents.task import Task, info_value, resolve_task
from coagents.trainer import EVAL_SEED_OFFSET, DivergenceError, Trainer, TrainerSettings
from coagents.vector_env import make_vector_env
from envs.dynamics import in_goal
from envs.task import LidarRoomTask
from tests.trainer_helpers import CounterEnv, FakeLearner, counter_trainer

ROOT = Path(__file__).resolve().parents[1]
HEAD = {"trial", "episode", "steps", "return", "terminated", "censored", "global_step", "wall_time"}


def without_wall_time(rows):
    return [{k: v for k, v in row.items() if k != "wall_time"} for row in rows]


def events(run_dir: Path) -> EventAccumulator:
    acc = EventAccumulator(
        str(run_dir / "tb"), size_guidance={"images": 0, "histograms": 0, "scalars": 0}
    )
    acc.Reload()
    return acc


def generic_cartpole(trials: int = 2, seed: int = 0):
    """The generic network on CartPole, built as train.py builds it."""
    from hydra import compose, initialize_config_dir

    from coagents.config import register_configs
    from coagents.experiment import build_env, build_learner

    register_configs()
    overrides = ["env=cartpole", "network=generic", f"trainer.trials={trials}", f"seed={seed}"]
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    env = build_env(cfg)
    return env, build_learner(cfg, env)


# -- the trainer knows no task --------------------------------------------------------------
def test_trainer_source_holds_no_task_knowledge():
    source = Path(trainer_module.__file__).read_text().lower()
    for word in ("lidar", "straight", "action_velocity", "3.98", "primitive_speed", "room"):
        assert word not in source, word


class SpyOnCartPole:
    """A one-trial learner that records what the trainer gives it (``seen``): each act's
    ``("act", obs, final_obs)`` and each learn's ``("learn", truncated)``; acts 0."""

    batch_size = 1

    def __init__(self) -> None:
        self.seen: list[tuple] = []

    def act(self, obs, final_obs=None):
        self.seen.append(("act", obs.clone(), None if final_obs is None else final_obs.clone()))
        return torch.zeros(1, dtype=torch.long)

    def learn(self, reward, terminated, truncated, mask=None):
        self.seen.append(("learn", None if truncated is None else truncated.clone()))
        return {}

    def reset(self, mask):
        pass

    def state_dict(self):
        return {}


def spy_on_a_cut(tmp_path) -> list[tuple]:
    """What the trainer gave a learner over one CartPole episode cut at 3 steps (pushed
    left three times, it does not fall)."""
    spy = SpyOnCartPole()
    env = make_vector_env("CartPole-v1", 1, max_episode_steps=3)
    settings = TrainerSettings(episodes=1, progress=False)
    Trainer(spy, env, tmp_path, settings, tensorboard=False, seed=0).run()
    return spy.seen


def test_trainer_passes_final_obs_and_both_flags_at_a_cut(tmp_path):
    """At a time-limit cut the learner gets final_obs and truncated; elsewhere neither."""
    seen = spy_on_a_cut(tmp_path)
    learns = [call[1] for call in seen if call[0] == "learn"]
    acts = [call[2] for call in seen[1:] if call[0] == "act"]
    # CartPole pushed left three times does not fall: the episode is cut at step 3
    assert [t is None for t in learns] == [True, True, False]
    assert bool(learns[-1].all())
    assert acts[0] is None and acts[1] is None and acts[2] is not None
    assert acts[2].shape == (1, 4)


def test_hook_metrics_sum_mean_and_start_by_hand(tmp_path):
    """Copy 0 terminates every 3 steps: x = 1, 2, 3, so sum 6, mean 2; start value 100."""
    trainer, _, _ = counter_trainer(
        tmp_path, [3, 2], TrainerSettings(episodes=2, progress=False, failure_steps=None)
    )
    summary = trainer.run()
    rows = read_metrics(tmp_path)
    assert set(rows[0]) == HEAD | {"x_sum", "x_mean", "start", "td_abs/agent"}
    by = {(r["trial"], r["episode"]): r for r in rows}
    assert (by[0, 0]["x_sum"], by[0, 0]["x_mean"], by[0, 0]["start"]) == (6.0, 2.0, 100.0)
    assert (by[1, 1]["x_sum"], by[1, 1]["x_mean"], by[1, 1]["steps"]) == (3.0, 1.5, 2)
    assert by[0, 1]["global_step"] == 6 and by[0, 1]["return"] == 3.0
    assert all(r["td_abs/agent"] == 0.5 and not r["censored"] for r in rows)
    assert summary["episodes_done"] == [2, 2] and summary["censored_episodes"] == 0
    task = json.loads((tmp_path / "task.json").read_text())
    assert task["goal"] is False and task["labels"]["steps"] == "episode length"
    assert task["metrics"]["x_mean"] == {"reduce": "mean", "tag": "x", "label": "x per step"}


def test_a_metric_the_env_does_not_report_is_an_error_naming_it(tmp_path):
    trainer, raw, _ = counter_trainer(tmp_path, [3])
    raw.report_x = False
    with pytest.raises(ValueError, match="metric 'x_sum' needs info\\['x_sum'\\]"):
        trainer.run()


def test_hook_validation_names_the_hook_and_key():
    class Bad:
        name = "bad"
        metrics = {"steps": {"reduce": "mean"}}

    with pytest.raises(ValueError, match="'bad'.*'steps'.*reserved"):
        resolve_task(Bad())
    Bad.metrics = {"v": {"reduce": "median"}}
    with pytest.raises(ValueError, match="'v': reduce must be one of"):
        resolve_task(Bad())
    Bad.metrics = {"v": {"reduce": "start"}}
    with pytest.raises(TypeError, match="episode_start"):
        resolve_task(Bad())
    spec = resolve_task(Task())
    assert (spec.goal, spec.metrics, spec.length_label) == (False, [], "episode length")


def test_info_value_honours_gymnasium_masks_and_final_info():
    """SyncVectorEnv in same-step autoreset: the ended copy's value is in final_info."""
    info = {
        "v": np.array([0.0, 2.0, 3.0]),
        "_v": np.array([False, True, True]),  # copy 0 was reset: its info is the reset's
        "final_info": {"v": np.array([7.0, 0.0, 0.0]), "_v": np.array([True, False, False])},
        "_final_info": np.array([True, False, False]),
    }
    assert info_value(info, "v", "cpu").tolist() == [7.0, 2.0, 3.0]
    masked = {"v": np.array([1.0, 5.0]), "_v": np.array([True, False])}
    assert info_value(masked, "v", "cpu").tolist() == [1.0, 0.0]
    assert info_value({}, "v", "cpu") is None
    t = torch.ones(2)
    assert info_value({"v": t}, "v", "cpu") is t  # tensors pass through, no copy


def test_generic_task_records_return_and_length_only(tmp_path):
    env, learner = generic_cartpole()
    settings = TrainerSettings(episodes=3, progress=False)
    Trainer(learner, env, tmp_path, settings, tensorboard=False).run()
    rows = read_metrics(tmp_path)
    assert set(rows[0]) == HEAD | {"td_abs/agent", "td_abs/features"}
    assert all(r["return"] == r["steps"] for r in rows)  # CartPole pays 1 per step
    assert json.loads((tmp_path / "task.json").read_text())["task"] == "generic"


# -- the LIDAR room's task, by hand ----------------------------------------------------------
def test_lidar_columns_by_hand(tmp_path):
    """Actuator 0 (+x) always on, no noise: commanded speed 0.25 every step; the agent moves
    0.025 a step until the wall x = 10 (or the goal); episodes cut at 40 steps."""
    B, cap, seed = 4, 40, 11
    env = make_vector_env("LidarRoom-v0", B, max_episode_steps=cap, kwargs={"noise": 0.0})
    probe = make_vector_env("LidarRoom-v0", B, kwargs={"noise": 0.0})
    probe.reset(seed=seed)
    starts = probe.unwrapped.positions.double().numpy()

    class PlusX(FakeLearner):
        def act(self, obs, final_obs=None):
            a = torch.zeros(self.batch_size, 50)
            a[:, 0] = 1
            return a

    settings = TrainerSettings(episodes=1, progress=False, primitives_node=None)
    Trainer(PlusX(B), env, tmp_path, settings, seed=seed, tensorboard=False).run()
    rows = {r["trial"]: r for r in read_metrics(tmp_path)}
    for trial, (x, y) in enumerate(starts):
        path, steps = [], 0
        while steps < cap:  # the room's rules for this one action, by hand
            x, steps = min(x + 0.025, 10.0), steps + 1
            path.append(x)
            if in_goal(x, y):
                break
        row = rows[trial]
        assert row["steps"] == steps and row["terminated"] == in_goal(x, y)
        assert row["speed"] == pytest.approx(0.25, abs=1e-6)
        moved = (path[-1] - starts[trial][0]) / (steps * 0.1)
        assert row["moved_speed"] == pytest.approx(moved, abs=1e-4)
        distance = math.hypot(starts[trial][0] - 5, y - 5)
        assert row["straight_steps"] == math.ceil((distance - 1) / 0.398)


def test_lidar_hook_pictures_speeds_and_summary(tmp_path):
    """The paper network on the room: primitive speeds per primitive (zero-padded tags),
    both speed labels on the primitive picture, an environment picture with a legend."""
    from tests.test_paper_network import build

    _, env, net = build("network=paper_cn", "trainer.trials=2", "trainer.episode_step_cap=30")
    env = make_vector_env("LidarRoom-v0", 2, max_episode_steps=30, render=True)
    settings = TrainerSettings(episodes=2, progress=False, histogram_every=1, image_every=1)
    summary = Trainer(net, env, tmp_path, settings).run()
    acc = events(tmp_path)
    tags = acc.Tags()
    speeds = [f"coagents/primitives/expected_speed/{i:02d}" for i in range(1, 11)]
    for tag in (*speeds, "charts/commanded_speed", "charts/moved_speed"):
        assert tag in tags["scalars"], tag
    assert {"images/motor_primitives", "images/environment"} <= set(tags["images"])
    for tag in tags["images"]:  # no duplicate final images
        steps = [e.step for e in acc.Images(tag)]
        assert len(steps) == len(set(steps)), tag
    expected = np.array(summary["primitive_speeds"])
    assert expected.shape == (2, 10)
    assert summary["primitive_speed_mean"] == pytest.approx(expected.mean())
    scalar = acc.Scalars(speeds[2])[-1].value
    assert scalar == pytest.approx(expected[:, 2].mean(), rel=1e-5)
    thresholded = np.array(summary["primitive_thresholded_speeds"])
    assert thresholded.shape == (2, 10) and not np.allclose(thresholded, expected)


def test_primitive_and_environment_figures_say_what_they_show():
    from envs.figures import SPEED_NOTE, environment_figure, primitive_figure

    probs = np.zeros((10, 50))
    probs[0, :25] = 0.9  # 25 contiguous actuators: the maximum speed 3.98
    fig = primitive_figure(probs, expected=np.full(10, 1.5))
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[0] == "P01\nthresholded 3.98\nexpected 1.50"
    assert titles[9].startswith("P10\nthresholded 0.00")
    notes = " ".join(t.get_text() for t in fig.texts)
    assert SPEED_NOTE["thresholded"] in notes and SPEED_NOTE["expected"] in notes
    fig = environment_figure(np.zeros((40, 40, 3), dtype=np.uint8), modified=True)
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "goal (terminal disc)" in legend and "on, suppressed" in legend


# -- censored episodes ----------------------------------------------------------------------
def test_step_cap_and_failure_write_censored_rows(tmp_path):
    """Copy 0 never ends and fails at 5 steps; copy 1 ends every 4 steps and hits its
    7-step cap inside its second episode (3 steps in); copy 2 ends every step, so its
    seventh episode ends exactly at the cap (no censored row)."""
    settings = TrainerSettings(episodes=10, progress=False, failure_steps=5, trial_step_cap=7)
    trainer, _, _ = counter_trainer(tmp_path, [0, 4, 1], settings)
    summary = trainer.run()
    rows = read_metrics(tmp_path)
    by = {(r["trial"], r["episode"]): r for r in rows}
    assert sorted(by) == [(0, 0), (1, 0), (1, 1)] + [(2, e) for e in range(7)]
    assert by[0, 0]["censored"] and not by[0, 0]["terminated"]
    assert (by[0, 0]["steps"], by[0, 0]["return"], by[0, 0]["x_sum"]) == (5, 5.0, 15.0)
    assert by[1, 1]["censored"] and by[1, 1]["steps"] == 3 and by[1, 1]["x_mean"] == 2.0
    assert not by[1, 0]["censored"] and by[1, 0]["terminated"]
    assert not any(by[2, e]["censored"] for e in range(7)) and by[2, 6]["terminated"]
    assert summary["status"] == ["failed", "step_cap", "step_cap"]
    assert summary["episodes_done"] == [0, 1, 7] and summary["censored_episodes"] == 2


class MaskRecorder(FakeLearner):
    """A FakeLearner that records the ``mask`` of every learn call."""

    def __init__(self, batch: int) -> None:
        super().__init__(batch)
        self.masks: list[list[bool]] = []

    def learn(self, reward, terminated, truncated=None, *, mask=None):
        self.masks.append(mask.tolist())
        return super().learn(reward, terminated, truncated, mask=mask)


def test_a_done_trial_stops_learning_at_the_step_it_is_done(tmp_path):
    """Copy 0 ends an episode every step, copy 1 every 3: with 4 episodes each, copy 0 is
    done after step 4 and copy 1 after step 12. The learn mask (the live trials) drops
    copy 0 from step 5 on, no row of a fifth episode is written, and the episode counts
    (``episodes_done``, and ``episode``: a copy of them as a tensor) stop at 4."""
    settings = TrainerSettings(episodes=4, progress=False, failure_steps=None)
    learner = MaskRecorder(2)
    trainer, _, _ = counter_trainer(tmp_path, [1, 3], settings, learner=learner)
    summary = trainer.run()
    assert learner.masks == [[True, True]] * 4 + [[False, True]] * 8
    rows = read_metrics(tmp_path)
    assert sorted((r["trial"], r["episode"]) for r in rows) == [
        (t, e) for t in (0, 1) for e in range(4)
    ]
    assert summary["episodes_done"] == [4, 4] and trainer.episodes_done == [4, 4]
    counts = trainer.episode
    assert counts.dtype == torch.long and counts.tolist() == [4, 4]
    counts[0] = 0  # (a copy: the trainer's counts are its own)
    assert trainer.episodes_done == [4, 4]


# -- TensorBoard ----------------------------------------------------------------------------
def test_resume_keeps_every_episode_point_in_tensorboard(tmp_path):
    """Issue 14.7: the episode that ends at the checkpoint's step is not purged on resume."""
    settings = dict(episodes=6, progress=False)
    env, learner = generic_cartpole(trials=1)
    Trainer(learner, env, tmp_path, TrainerSettings(**settings, stop_after_episodes=3)).run()
    env, learner = generic_cartpole(trials=1)
    Trainer(learner, env, tmp_path, TrainerSettings(**settings)).run(resume=True)
    points = events(tmp_path).Scalars("charts/episodes")
    assert [p.value for p in points] == [1, 2, 3, 4, 5, 6]
    assert len({p.step for p in points}) == 6


def test_dashboard_tags_padded_hyperparameters_once_hparams_with_the_network(tmp_path):
    from tensorboard.plugins.hparams import plugin_data_pb2

    env, learner = generic_cartpole(trials=3)
    settings = TrainerSettings(episodes=4, progress=False, histogram_every=1)
    Trainer(learner, env, tmp_path, settings).run(hparams={"seed": 0, "env": "CartPole-v1"})
    acc = events(tmp_path)
    tags = acc.Tags()
    assert {"trials/episode_steps/00", "trials/episode_return/02"} <= set(tags["scalars"])
    assert [e.step for e in acc.Histograms("coagents/agent/alpha")] == [0]  # constant: once
    assert len(acc.Histograms("coagents/agent/weight")) >= 4  # weights: every interval
    data = acc.SummaryMetadata("_hparams_/session_start_info").plugin_data.content
    info = plugin_data_pb2.HParamsPluginData.FromString(data).session_start_info
    assert {"seed", "env", "network/agent/alpha", "network/features/epsilon"} <= set(info.hparams)
    assert padded(5, 3) == "05" and padded(5, 101) == "005" and padded(99, 100) == "99"


# -- evaluation -----------------------------------------------------------------------------
def test_evaluation_is_greedy_learns_nothing_and_leaves_training_untouched(tmp_path):
    """A learner whose training actions come from torch's global generator (and the reward
    is 1 + action), whose greedy copies draw from it too: the training rows with
    evaluations must equal those without, bit for bit; greedy actions (1) pay 2 a step."""
    plain = TrainerSettings(episodes=6, progress=False, failure_steps=None)
    settings = TrainerSettings(
        episodes=6, progress=False, failure_steps=None, eval_every=2, eval_episodes=2
    )
    trainer, _, learner = counter_trainer(tmp_path / "eval", [3, 4], settings, action_reward=True)
    torch.manual_seed(0)
    trainer.run()
    assert learner.eval_acts == 0 and learner.training  # the copies acted, not the learner
    train_rows = read_metrics(tmp_path / "eval")
    other, _, _ = counter_trainer(tmp_path / "plain", [3, 4], plain, action_reward=True)
    torch.manual_seed(0)
    other.run()
    plain_rows = read_metrics(tmp_path / "plain")
    assert len({r["return"] for r in plain_rows}) > 1  # the returns do follow the draws
    assert without_wall_time(train_rows) == without_wall_time(plain_rows)
    rows = read_metrics(tmp_path / "eval" / "eval")
    # rounds at progress 2, 4 and 6 (the end): 2 episodes x 2 trials each
    assert [r["round"] for r in rows] == [0] * 4 + [1] * 4 + [2] * 4
    assert {(r["trial"], r["episode"]) for r in rows if r["round"] == 1} == {
        (t, e) for t in range(2) for e in range(2)
    }
    for r in rows:
        assert r["steps"] == (3 if r["trial"] == 0 else 4) and r["return"] == 2 * r["steps"]
        assert "td_abs/agent" not in r and r["x_sum"] == r["steps"] * (r["steps"] + 1) / 2
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["final_eval"]["round"] == 2
    assert summary["final_eval"]["return_mean"] == pytest.approx(7.0)  # trials: 6 and 8
    assert summary["final_eval"]["return_sem"] == pytest.approx(1.0)


def test_evaluation_resumes_exactly(tmp_path):
    """Stopped after 3 episodes and resumed: the evaluation table equals an uninterrupted run's."""
    settings = dict(episodes=6, progress=False, failure_steps=None, eval_every=2, eval_episodes=1)
    counter_trainer(tmp_path / "whole", [3, 2], TrainerSettings(**settings))[0].run()
    part = TrainerSettings(**settings, stop_after_episodes=3)
    counter_trainer(tmp_path / "part", [3, 2], part)[0].run()
    assert [r["round"] for r in read_metrics(tmp_path / "part" / "eval")] == [0, 0]
    trainer = counter_trainer(tmp_path / "part", [3, 2], TrainerSettings(**settings))[0]
    trainer.run(resume=True)
    whole = read_metrics(tmp_path / "whole" / "eval")
    assert [r["round"] for r in whole] == [0, 0, 1, 1, 2, 2]
    resumed = read_metrics(tmp_path / "part" / "eval")
    assert without_wall_time(resumed) == without_wall_time(whole)


def test_evaluation_episodes_are_cut_at_the_eval_step_cap(tmp_path):
    """Copy 1 never ends: in training it fails at 10 steps, in evaluation it is cut at 5."""
    settings = TrainerSettings(
        episodes=2, progress=False, failure_steps=10, eval_every=1, eval_episodes=1,
        eval_step_cap=5,
    )  # fmt: skip
    trainer, _, _ = counter_trainer(tmp_path, [2, 0], settings)
    trainer.run()
    rows = {r["trial"]: r for r in read_metrics(tmp_path / "eval")}
    assert not rows[0]["censored"] and rows[0]["steps"] == 2 and rows[0]["terminated"]
    assert rows[1]["censored"] and rows[1]["steps"] == 5 and not rows[1]["terminated"]
    assert rows[1]["train_episodes"] == 0 and rows[0]["train_episodes"] == 2


def test_evaluation_needs_a_greedy_mode():
    class NoTrain:
        batch_size = 1

    env = make_vector_env("CartPole-v1", 1)
    with pytest.raises(TypeError, match="greedy mode"):
        Trainer(NoTrain(), env, "/tmp/none", TrainerSettings(eval_every=1), tensorboard=False)


# -- the divergence guard -------------------------------------------------------------------
@pytest.mark.parametrize("checkpoint_every", [0, 1])
def test_parameter_guard_stops_a_diverging_learner(tmp_path, checkpoint_every):
    """The TD signals stay finite; the weight becomes inf at learn 40: caught within the
    check interval (10 steps), the summary says why, and the hint fits the settings."""
    settings = TrainerSettings(
        episodes=100, progress=False, failure_steps=None, param_check_every=10,
        checkpoint_every=checkpoint_every,
    )  # fmt: skip
    learner = FakeLearner(2, blow_up_at=40)
    trainer, _, _ = counter_trainer(tmp_path, [50, 50], settings, learner=learner)
    message = r"parameter 'weight' is not finite at step 40 \(trials \[0\]\)"
    with pytest.raises(DivergenceError, match=message) as info:
        trainer.run()
    hint = "set trainer.checkpoint_every"
    assert (hint in str(info.value)) == (checkpoint_every == 0)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stopped_by"] == "divergence" and "weight" in summary["error"]


def test_huge_finite_weights_and_failing_pictures_do_not_kill_a_finished_run(tmp_path):
    """TensorBoard's default histogram fails on finite values above 1e20; a hook whose
    picture raises: the run still ends with its summary, the failures recorded."""

    class Node(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("weight", torch.tensor([[3e38, -3e38, 1e30]] * 2))

    class Huge(FakeLearner):
        def __init__(self):
            super().__init__(2)
            self.nodes = {"agent": Node()}

    class BadPictures:
        name = "bad_pictures"

        def images(self, ctx):
            raise RuntimeError("no pictures today")

    env = make_vector_env("CartPole-v1", 2)
    settings = TrainerSettings(episodes=2, progress=False, image_every=1, histogram_every=1)
    with pytest.warns(RuntimeWarning, match="logging skipped task.images"):
        summary = Trainer(Huge(), env, tmp_path, settings, task=BadPictures()).run()
    assert json.loads((tmp_path / "summary.json").read_text())["logging_errors"] == [
        "task.images: RuntimeError: no pictures today"
    ]
    assert summary["episodes_done"] == [2, 2]
    histogram = events(tmp_path).Histograms("coagents/agent/weight")[-1].histogram_value
    assert (histogram.min, histogram.max) == (pytest.approx(-3e38), pytest.approx(3e38))


# -- stopping, extending, identity ------------------------------------------------------------
def test_request_stop_mid_episode_then_resume_is_exact(tmp_path):
    settings = TrainerSettings(episodes=6, progress=False)
    env, learner = generic_cartpole(trials=2, seed=4)
    Trainer(learner, env, tmp_path / "whole", settings, tensorboard=False).run()
    env, learner = generic_cartpole(trials=2, seed=4)
    trainer = Trainer(learner, env, tmp_path / "part", settings, tensorboard=False, seed=0)
    original = learner.act

    def act(obs, final_obs=None, _count=[0]):  # noqa: B006  (a call counter)
        _count[0] += 1
        if _count[0] == 37:
            trainer.request_stop("test")
        return original(obs, final_obs=final_obs)

    learner.act = act
    summary = trainer.run()
    assert summary["interrupted"] and summary["stopped_by"] == "test"
    assert summary["global_step"] == 36  # the step boundary after the request
    saved = json.loads((tmp_path / "part" / "summary.json").read_text())
    assert saved["stopped_by"] == "test"
    env, learner = generic_cartpole(trials=2, seed=4)
    Trainer(learner, env, tmp_path / "part", settings, tensorboard=False).run(resume=True)
    whole, resumed = read_metrics(tmp_path / "whole"), read_metrics(tmp_path / "part")
    assert without_wall_time(resumed) == without_wall_time(whole)


def test_extending_on_resume_reopens_only_trials_done_by_the_old_count(tmp_path):
    settings = TrainerSettings(episodes=2, progress=False, failure_steps=5)
    trainer, raw, learner = counter_trainer(tmp_path, [3, 0], settings)
    first = trainer.run()
    assert first["status"] == ["done", "failed"]
    longer = TrainerSettings(episodes=4, progress=False, failure_steps=5)
    trainer, raw, learner = counter_trainer(tmp_path, [3, 0], longer)
    summary = trainer.run(resume=True)
    assert summary["status"] == ["done", "failed"] and summary["episodes_done"] == [4, 0]
    assert learner.resets == [[True, False]]  # the reopened trial's episodic state cleared
    rows = [r for r in read_metrics(tmp_path) if r["trial"] == 0]
    assert [r["episode"] for r in rows] == [0, 1, 2, 3] and all(r["steps"] == 3 for r in rows)


def test_identity_is_passed_to_the_checkpoint_functions(tmp_path, monkeypatch):
    calls = []

    def save(state, path, **kwargs):
        calls.append(("save", kwargs))
        return path

    monkeypatch.setattr(trainer_module, "save_atomic", save)
    trainer, _, _ = counter_trainer(tmp_path, [2], identity={"run_id": "abc"})
    trainer.run()
    assert calls and all(kw == {"identity": {"run_id": "abc"}} for _, kw in calls)
    calls.clear()
    counter_trainer(tmp_path, [2])[0].run()
    assert calls and all(kw == {} for _, kw in calls)


def test_lidar_hook_is_found_on_both_implementations():
    assert isinstance(LidarRoomTask(), LidarRoomTask)
    from coagents.task import find_hook

    assert type(find_hook(make_vector_env("LidarRoom-v0", 2))).__name__ == "LidarRoomTask"
    assert type(find_hook(make_vector_env("CartPole-v1", 2))) is Task
    assert CounterEnv([1]).num_envs == 1


def test_the_progress_bar_shows_the_recent_episode_length(tmp_path):
    """Episodes of 3 and 2 steps: the bar counts every episode and, refreshed at most
    as often as it is drawn, shows the mean length of the recent ones."""
    settings = TrainerSettings(episodes=4, progress=True, failure_steps=None)
    trainer, _, _ = counter_trainer(tmp_path, [3, 2], settings)
    trainer.run()
    bar = trainer._bar
    assert bar.n == 8
    assert bar.postfix.startswith("episode_length=")
    assert 2.0 <= float(bar.postfix.split(",")[0].split("=")[1]) <= 3.0


# -- time limits, caps and clocks across a resume; evaluation's seeds and generators ----------
def test_trainer_bootstraps_from_the_cut_episode_s_last_observation_not_the_reset_one(tmp_path):
    """At a time-limit cut, ``final_obs`` is the observation the cut episode ended in (the
    same CartPole, seeded alike and pushed left three times, reaches it), while ``obs``
    already starts the next episode (another state)."""
    acts = [call[1:] for call in spy_on_a_cut(tmp_path) if call[0] == "act"]
    single = gym.make("CartPole-v1", max_episode_steps=3)
    first, _ = single.reset(seed=0)  # (SyncVectorEnv seeds copy i with seed + i)
    for _ in range(3):
        last, _, terminated, truncated, _ = single.step(0)
    assert truncated and not terminated
    obs, final = acts[3]  # the act after the third step: the cut
    torch.testing.assert_close(final[0], torch.as_tensor(last))
    assert not torch.equal(final[0], obs[0])
    torch.testing.assert_close(acts[0][0][0], torch.as_tensor(first))


def test_an_env_that_cuts_an_episode_without_its_final_observation_is_refused(tmp_path):
    """A cut reported without ``info["final_obs"]`` was passed on as no cut at all: the
    learner bootstrapped from the next episode's first observation and kept its traces
    across the boundary. It is an error, naming the key."""

    class NoFinalObs(Trainer):
        def _env_step(self, env, action):
            obs, reward, terminated, truncated, info = super()._env_step(env, action)
            return obs, reward, terminated, truncated, {}

    env = make_vector_env("CartPole-v1", 2, max_episode_steps=3)
    settings = TrainerSettings(episodes=2, progress=False)
    trainer = NoFinalObs(FakeLearner(2), env, tmp_path, settings, tensorboard=False, seed=0)
    with pytest.raises(ValueError, match=r"truncated\) but its info has no 'final_obs'"):
        trainer.run()


def test_a_resumed_run_with_caps_and_censored_rows_equals_an_uninterrupted_one(tmp_path):
    """Every counter the caps read survives a stop and resume: the rows and the summary
    equal an uninterrupted run's.

    Copy 0 never ends: it fails at step 5 (a censored row; ``censored`` = 1 before the
    stop). Copy 1 ends every 3 steps, so the slowest trial's third episode ends at step 9,
    where ``stop_after_episodes=3`` stops the first part; its 20-step cap then falls 2 steps
    into its seventh episode (a second censored row: steps 2, x_sum 1 + 2 = 3). Copy 2 ends
    every 2 steps and is 1 step into its fifth episode at the stop (its step count in
    progress must come back); its tenth episode ends at step 20, the cap (not censored).
    """
    settings = dict(episodes=10, progress=False, failure_steps=5, trial_step_cap=20)
    whole, _, _ = counter_trainer(tmp_path / "whole", [0, 3, 2], TrainerSettings(**settings))
    expected = whole.run()
    part = TrainerSettings(**settings, stop_after_episodes=3)
    first = counter_trainer(tmp_path / "part", [0, 3, 2], part)[0].run()
    assert first["global_step"] == 9 and first["censored_episodes"] == 1
    resumed, _, _ = counter_trainer(tmp_path / "part", [0, 3, 2], TrainerSettings(**settings))
    summary = resumed.run(resume=True)
    rows = read_metrics(tmp_path / "whole")
    assert without_wall_time(read_metrics(tmp_path / "part")) == without_wall_time(rows)
    by = {(r["trial"], r["episode"]): r for r in rows}
    assert by[1, 6]["censored"] and (by[1, 6]["steps"], by[1, 6]["x_sum"]) == (2, 3.0)
    assert not by[2, 9]["censored"] and by[2, 9]["global_step"] == 20
    assert expected["status"] == ["failed", "step_cap", "done"]
    for key in ("status", "episodes_done", "censored_episodes", "global_step"):
        assert summary[key] == expected[key], key
    assert summary["censored_episodes"] == 2
    saved = json.loads((tmp_path / "part" / "summary.json").read_text())
    assert saved["censored_episodes"] == 2


def test_a_time_limit_cut_is_neither_terminated_nor_censored_in_either_table(tmp_path):
    """CartPole cut at 3 steps (no policy topples it that fast): the training row and the
    greedy evaluation row each say ``terminated: false`` (a time limit is not a terminal
    state) and ``censored: false`` (the episode did end, at its limit), 3 steps, return 3."""
    env = make_vector_env("CartPole-v1", 1, max_episode_steps=3)
    settings = TrainerSettings(episodes=1, progress=False, eval_every=1, eval_episodes=1)
    Trainer(FakeLearner(1), env, tmp_path, settings, tensorboard=False).run()
    for rows in (read_metrics(tmp_path), read_metrics(tmp_path / "eval")):
        assert len(rows) == 1
        row = rows[0]
        assert (row["steps"], row["return"]) == (3, 3.0)
        assert row["terminated"] is False and row["censored"] is False


def test_an_evaluation_episode_cut_at_the_cap_is_followed_by_one_from_the_start(tmp_path):
    """Copy 1 never ends: each of its two evaluation episodes is cut at 5 steps, and the
    second starts afresh (count 0, start value 100), so both have x = 1..5, x_sum 15,
    not 6..10 (x_sum 40, start 105) as a copy left running would give."""
    settings = TrainerSettings(
        episodes=1, progress=False, failure_steps=10, eval_every=1, eval_episodes=2,
        eval_step_cap=5,
    )  # fmt: skip
    trainer, _, _ = counter_trainer(tmp_path, [2, 0], settings)
    trainer.run()
    rows = [r for r in read_metrics(tmp_path / "eval") if r["trial"] == 1]
    assert [r["episode"] for r in rows] == [0, 1]
    for r in rows:
        assert r["censored"] and r["steps"] == 5
        assert (r["x_sum"], r["start"]) == (15.0, 100.0)


def test_evaluation_leaves_numpy_s_global_generator_as_it_found_it(tmp_path):
    """A learner drawing from numpy's global generator, in training and in greedy mode (a
    user's learner may): the training rows with evaluations equal those without, bit for
    bit (rewards 1 + action follow the draws), as for torch's generator."""

    class NumpyLearner(FakeLearner):
        def act(self, obs, final_obs=None):
            draws = np.random.random(self.batch_size)  # noqa: NPY002  (the global one)
            return torch.as_tensor(draws < 0.5).long()

    def rows(path, **evaluation):
        settings = TrainerSettings(episodes=6, progress=False, failure_steps=None, **evaluation)
        trainer, _, _ = counter_trainer(
            path, [3, 4], settings, learner=NumpyLearner(2), action_reward=True
        )
        np.random.seed(0)  # noqa: NPY002
        trainer.run()
        return without_wall_time(read_metrics(path))

    plain = rows(tmp_path / "plain")
    assert len({r["return"] for r in plain}) > 1  # the returns do follow the draws
    assert rows(tmp_path / "eval", eval_every=2, eval_episodes=2) == plain


def test_every_evaluation_starts_from_the_same_seeded_states(tmp_path):
    """Evaluation resets its env with ``seed + EVAL_SEED_OFFSET`` each round (common random
    numbers): a greedy learner that always pushes right gets, in every round, the episode
    lengths of CartPoles reset with seeds ``seed + EVAL_SEED_OFFSET + i`` (then reset
    unseeded for the next episode, as the vector env's autoreset does), worked out here
    on single envs."""
    seed = 7
    env = make_vector_env("CartPole-v1", 2)
    settings = TrainerSettings(
        episodes=4, progress=False, eval_every=2, eval_episodes=2, failure_steps=None
    )
    Trainer(FakeLearner(2), env, tmp_path, settings, tensorboard=False, seed=seed).run()
    expected = {}
    for trial in range(2):
        single = gym.make("CartPole-v1")
        single.reset(seed=seed + EVAL_SEED_OFFSET + trial)
        for episode in range(2):
            steps, terminated = 0, False
            while not terminated:
                steps += 1
                terminated = single.step(1)[2]
            expected[trial, episode] = steps
            single.reset()
    rows = read_metrics(tmp_path / "eval")
    assert sorted({r["round"] for r in rows}) == [0, 1]
    for r in rows:
        assert r["steps"] == expected[r["trial"], r["episode"]], r
        assert r["terminated"] and not r["censored"]


def test_a_resumed_run_s_clock_goes_on_from_the_checkpoint_s(tmp_path):
    """Wall times add up over segments: a checkpoint recording 1000 s of earlier running
    gives every later row and the summary a wall time of at least 1000 s."""
    settings = dict(episodes=6, progress=False, failure_steps=None)
    part = TrainerSettings(**settings, stop_after_episodes=3)
    counter_trainer(tmp_path, [3, 2], part)[0].run()
    state = load_checkpoint(tmp_path)
    assert state["trainer"]["elapsed"] < 1000.0
    state["trainer"]["elapsed"] = 1000.0
    save_atomic(state, tmp_path / CHECKPOINT_NAME)
    before = len(read_metrics(tmp_path))
    summary = counter_trainer(tmp_path, [3, 2], TrainerSettings(**settings))[0].run(resume=True)
    later = read_metrics(tmp_path)[before:]
    assert later and all(r["wall_time"] >= 1000.0 for r in later)
    assert summary["wall_seconds"] >= 1000.0
