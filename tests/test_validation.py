"""Silently accepted inputs are refused before training, naming the key (15.4, 15.6, 14.6)."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

import train as train_script
from coagents.errors import ConfigError, RunDirError
from tests.helpers import ROOT, train


def check_new_run(tmp_path, *overrides: str):
    """train.py's checks and build for a new run with ``overrides`` (nothing written)."""
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    run = tmp_path / "run"
    experiment, _ = train_script.prepare_run(cfg, run, list(overrides), None)
    experiment.env.close()
    assert not run.exists()
    return experiment


DANGLING = "+network.nodes.extra={module:{_target_:coagents.units.TDCritic},inputs:[lidar]}"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ((DANGLING,), "network: node 'extra': no path to the output 'action'"),
        (("logger.primitives_node=nothere",), "logger.primitives_node: the learner has no node"),
        (("logger.primitives_node=agent",), "node 'agent' \\(QLambda\\) holds no motor"),
        (("+trainer.episdoes=5",), "trainer.episdoes: no such setting .*did you mean trainer.e"),
        (("+foo=1",), "foo: no such setting"),
        (("network.nodes.agent.module.gamma=nan",), "network.nodes.agent.module.gamma must be a"),
        (("network.nodes.agent.module.alpha=inf",), "alpha must be a finite number, got inf"),
        (("env=cartpole", "network.features.lam.high=-inf"), "lam.high must be a finite"),
        (("env=pendulum", "network=generic", "+network.actor.low=nan"), "low must be a finite"),
        (("env=pendulum", "network=generic", "+network.actor.high=[nan]"), "high\\[0\\] must"),
        (("trainer.episodes=-3",), "trainer.episodes must be an integer >= 1, got -3"),
        (("seed=-1",), "seed must be an integer in \\[0, 2\\*\\*32 - 1\\], got -1"),
        (("seed=4294967296",), "seed must be an integer in"),
        (("env=cartpole", "env.obs_low=[0,0,0]", "env.obs_high=[1,1,1]"), "env.obs_low has 3"),
        (("env=cartpole", "env.obs_low=[0,0,0,0]", "env.obs_high=[1,1,1]"), "env.obs_high has 3"),
        (("env=cartpole", "env.obs_low=[0,0,0,2]", "env.obs_high=[1,1,1,1]"), "obs_low\\[3\\]"),
        (("env=gym",), "env.id is missing"),
        (("env=gym", "env.id=CartPole-v1"), "unbounded in dimensions \\[1, 3\\].*env.obs_low"),
        (("env=gym", "env.id=NoSuch-v0"), "env.id: unknown Gymnasium environment id"),
        (("env.id=MountainCar-v0",), "another env's kwargs\\? env=gym env.id=... starts"),
    ],
    ids=lambda value: value if isinstance(value, str) else " ".join(value),
)
def test_refused_before_training_naming_the_key(tmp_path, overrides, message):
    with pytest.raises(ConfigError, match=message) as info:
        check_new_run(tmp_path, *overrides)
    assert "\n" not in str(info.value)


def test_an_actor_bound_may_be_open_in_a_config(tmp_path):
    """-inf/inf leave a side of an actor's bounds open (GaussianActor's ``low``/``high``), in
    a config as in Python; a NaN there, or inf in a hyperparameter distribution, is refused
    (above)."""
    overrides = ("env=pendulum", "network=generic", "+network.actor.low=-inf")
    experiment = check_new_run(tmp_path, *overrides)  # (train.log would note its wide bounds)
    spec = experiment.learner.specs[experiment.learner.output_name]
    assert spec.low.tolist() == [-float("inf")] and spec.high.tolist() == [2.0]


@pytest.mark.parametrize("name", ["KS", "foo"])
def test_an_unknown_baseline_is_a_composition_error_listing_the_known_ones(name):
    with (
        pytest.raises(
            ConfigCompositionException, match=f"Could not find 'baseline/{name}'"
        ) as info,
        initialize_config_dir(str(ROOT / "conf"), version_base="1.3"),
    ):
        compose("config", overrides=[f"baseline={name}"])
    assert "ks" in str(info.value) and "nac" in str(info.value)


def test_a_baseline_is_trained_under_its_own_name(tmp_path):
    experiment = check_new_run(tmp_path, "baseline=ks", "trainer.trials=1")
    assert type(experiment.learner).__name__ == "KohlStone"


def test_a_new_run_into_a_directory_holding_a_run_is_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("{}\n")
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["env=cartpole"])
    with pytest.raises(RunDirError, match="already holds a run \\(metrics.jsonl\\); resume it"):
        train_script.prepare_run(cfg, run, ["env=cartpole"], None)
    assert (run / "metrics.jsonl").read_text() == "{}\n"


def test_the_primitives_node_is_found_by_default_on_the_paper_network(tmp_path):
    assert check_new_run(tmp_path, "trainer.trials=1").primitives_node == "primitives"
    assert check_new_run(tmp_path, "env=cartpole").primitives_node is None


def test_a_config_error_leaves_nothing_behind(tmp_path):
    """No empty run directory named after the defaults (14.6), and the exit status is 2."""
    result = train("trainer.episodes=-3", cwd=tmp_path, check=False)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("[train] config error: trainer.episodes must be")
    assert "Traceback" not in result.stderr
    assert list(tmp_path.iterdir()) == []
    # an explicit run directory that did not exist is removed too; one that existed stays
    made = tmp_path / "made" / "run"
    assert train(f"hydra.run.dir={made}", "seed=-1", check=False).returncode == 2
    assert not (tmp_path / "made").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    assert train(f"hydra.run.dir={kept}", "seed=-1", check=False).returncode == 2
    assert kept.is_dir()
