"""The paper's case study (Section 8): the network's structure, and that it learns.

The structure tests build ``network=paper_cn`` exactly as ``train.py`` does and
check the counts and the wiring of Figure 1. The learning test runs the
unchanged network for a short budget; the slow test runs one full trial.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from coagents.config import register_configs
from coagents.experiment import build_env, build_learner
from coagents.nodes import BasisNode, Multiplexer, RandomFeatures
from coagents.units import BernoulliActor, QLambda, TDCritic

ROOT = Path(__file__).resolve().parents[1]
# The short learning test: 4 trials x 60 episodes (~20,000 steps per trial).
# Measured on the 30-trial paper_fig2 run, split into seven disjoint groups of
# four trials: steps(last 10) / steps(first 10) = 0.045 ... 0.081 and the speed
# over the last 10 episodes 1.31 ... 1.50 (this test's own 4 trials, seed 0:
# 0.041 and 1.45; native kernels, docs/native.md). The thresholds below sit
# well outside that spread (the "under half of the first 10" tightened
# to a quarter; random actuators move at 0.78).
SHORT_EPISODES = 60
SHORT_STEPS_RATIO = 0.25
SHORT_SPEED = 1.0
register_configs()


def build(*overrides: str):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    env = build_env(cfg)
    return cfg, env, build_learner(cfg, env)


def test_paper_network_has_the_structure_of_figure_1():
    _, env, net = build("network=paper_cn", "trainer.trials=2")
    kinds = {name: type(module) for name, module in net.nodes.items()}
    assert kinds == {
        "lidar": BasisNode,
        "features": QLambda,
        "critic": TDCritic,
        "agent": QLambda,
        "primitives": BernoulliActor,
        "action": Multiplexer,
    }
    features, agent = net.nodes["features"], net.nodes["agent"]
    primitives, critic = net.nodes["primitives"], net.nodes["critic"]
    # 1000 binary feature coagents F_i over the 20 LIDAR readings plus a bias
    assert (features.n_units, features.n_actions, features.input_dim) == (1000, 2, 21)
    assert features.algorithm == "watkins" and features.weight.shape == (2, 21, 2000)
    # per-unit learning parameters drawn from distributions: they differ across units
    assert features.alpha.unique().numel() > 900 and features.lam.unique().numel() > 900
    # one agent choosing among 10 primitives from the 1000 features (plus a bias)
    assert (agent.n_units, agent.n_actions, agent.input_dim) == (1, 10, 1001)
    # 10 motor primitives P_i of 50 state-independent actor-critic coagents B_ij
    assert primitives.unit_shape == (10, 50) and primitives.state_independent
    assert primitives.weight.shape == (2, 500, 1)
    # one critic for all 500 of them, on the features
    assert critic.input_dim == 1001 and net.critics == ["critic"]
    assert net.graph["primitives"].critic == "critic"
    assert [n for n, node in net.graph.items() if node.critic is not None] == ["primitives"]
    # the multiplexer: the agent's choice selects a primitive's 50 actuator outputs
    assert net.graph["action"].inputs == ["agent", "primitives"]
    assert net.graph["features"].inputs == ["lidar"] and net.graph["lidar"].inputs == ["obs"]
    assert net.graph["agent"].inputs == ["features"] and net.graph["critic"].inputs == ["features"]
    assert net.schedule.k == 0  # APCA(0)
    n_coagents = features.n_units + primitives.n_units
    assert n_coagents == 1500
    action = net.act(env.reset(seed=0))
    assert action.shape == (2, 50) and set(action.unique().tolist()) <= {0, 1}


def test_selected_primitive_is_what_the_environment_receives():
    _, env, net = build("network=paper_cn", "trainer.trials=3")
    action = net.act(env.reset(seed=1))
    choice = net.nodes["agent"].a_cur[:, 0]
    draws = net.nodes["primitives"].a_cur.view(3, 10, 50)
    assert torch.equal(action, draws[torch.arange(3), choice])


def test_control_networks_have_fixed_random_features_and_the_same_rest():
    _, env, net = build("network=paper_cn_random_features", "trainer.trials=2")
    features = net.nodes["features"]
    assert isinstance(features, RandomFeatures) and features.n_features == 1000
    assert features.kind == "coin" and not features.learns
    assert net.nodes["agent"].input_dim == 1001
    assert net.nodes["primitives"].unit_shape == (10, 50)
    # coin features ignore the state: about half are on, fresh at every step
    obs = env.reset(seed=0)
    net.act(obs)
    first = net.nodes["agent"].x_cur[:, :1000].clone()
    net.act(obs)
    second = net.nodes["agent"].x_cur[:, :1000]
    assert 0.45 < first.mean() < 0.55 and 0.4 < (first != second).float().mean() < 0.6

    _, env, net = build("network=paper_cn_random_hyperplanes", "trainer.trials=2")
    features = net.nodes["features"]
    assert features.kind == "hyperplane" and features.weight.shape == (2, 1000, 21)
    obs = env.reset(seed=0)
    assert torch.equal(
        features.act(net.nodes["lidar"].act(obs)), features.act(net.nodes["lidar"].act(obs))
    )


def train(run: Path, *overrides: str, timeout: int = 1200) -> None:
    import subprocess
    import sys

    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "logger.progress=false",
            f"hydra.run.dir={run}",
            *overrides,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert result.returncode == 0, result.stderr


def test_short_run_learns_to_reach_the_goal_faster_with_faster_primitives(tmp_path):
    """The unchanged paper network, 4 trials x SHORT_EPISODES episodes (seed 0).

    Thresholds and their measured spread: see ``SHORT_*`` at the top.
    """
    run = tmp_path / "short"
    train(run, "trainer.trials=4", f"trainer.episodes={SHORT_EPISODES}", "logger.tensorboard=false")
    from coagents.metrics import read_metrics

    rows = read_metrics(run)
    first = [r["steps"] for r in rows if r["episode"] < 10]
    last = [r["steps"] for r in rows if r["episode"] >= SHORT_EPISODES - 10]
    assert sum(last) / len(last) < SHORT_STEPS_RATIO * sum(first) / len(first)
    speed = [r["speed"] for r in rows if r["episode"] >= SHORT_EPISODES - 10]
    assert sum(speed) / len(speed) > SHORT_SPEED
    summary = json.loads((run / "summary.json").read_text())
    assert summary["failed_trials"] == []


@pytest.mark.slow
def test_full_length_trial_meets_the_papers_targets(tmp_path):
    """One trial of 2000 episodes; checks the speed and steps-to-goal targets."""
    import subprocess
    import sys

    run = tmp_path / "full"
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "trainer.trials=1",
            "trainer.episodes=2000",
            "logger.progress=false",
            f"hydra.run.dir={run}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=7200,
    )
    assert result.returncode == 0, result.stderr
    from coagents.report import run_numbers

    numbers = run_numbers(run)
    assert numbers["speed"] >= 2.91, numbers
    assert numbers["steps_last"] <= 2.5 * numbers["straight_last"], numbers
    assert json.loads((run / "summary.json").read_text())["failed_trials"] == []
