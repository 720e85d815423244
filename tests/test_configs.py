"""Every shipped config composes, validates and instantiates; bad ones fail fast."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from coagents.config import ConfigError, register_configs, validate
from coagents.experiment import build_env, build_learner
from coagents.network import CoagentNetwork

CONF = Path(__file__).resolve().parents[1] / "conf"
register_configs()


def make_cfg(*overrides: str):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


PAIRS = [
    ("paper_cn", "lidar_room"),
    ("paper_cn", "lidar_room_modified"),
    ("paper_cn_random_features", "lidar_room"),
    ("paper_cn_actor_critic", "lidar_room"),
    ("generic", "cartpole"),
    ("generic", "acrobot"),
    ("generic", "lidar_room"),
]


@pytest.mark.parametrize(("network", "env"), PAIRS)
def test_network_and_env_configs_instantiate_and_act(network, env):
    cfg = make_cfg(f"network={network}", f"env={env}", "trainer.trials=2")
    validate(cfg)
    vec = build_env(cfg)
    learner = build_learner(cfg, vec)
    assert isinstance(learner, CoagentNetwork) and learner.batch_size == 2
    action = learner.act(vec.reset(seed=0))
    obs, reward, terminated, truncated, info = vec.step(action)
    learner.act(obs, final_obs=info["final_obs"] if bool(truncated.any()) else None)
    learner.learn(reward, terminated, truncated)
    vec.close()


EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiments_compose_and_validate(experiment):
    cfg = make_cfg(f"+experiment={experiment}")
    validate(cfg)
    assert cfg.name == experiment
    assert cfg.trainer.trials >= 1 and cfg.trainer.episodes >= 1


def test_paper_fig2_is_the_papers_experiment():
    cfg = make_cfg("+experiment=paper_fig2")
    assert (cfg.trainer.trials, cfg.trainer.episodes, cfg.trainer.k) == (30, 2000, 0)
    assert cfg.env.id == "LidarRoom-v0" and cfg.network.nodes.features.module.n_units == 1000
    assert make_cfg("+experiment=paper_fig2_modified").env.id == "LidarRoomModified-v0"


def test_paper_network_variants_differ_only_where_intended():
    def nodes(name):
        return OmegaConf.to_container(make_cfg(f"network={name}").network.nodes)

    paper = nodes("paper_cn")
    actor_critic = nodes("paper_cn_actor_critic")
    for name, kind in (
        ("paper_cn_random_features", "coin"),
        ("paper_cn_random_hyperplanes", "hyperplane"),
    ):
        control = nodes(name)
        assert control["features"]["module"]["_target_"] == "coagents.nodes.RandomFeatures"
        assert control["features"]["module"]["kind"] == kind
        assert {k: v for k, v in control.items() if k != "features"} == {
            k: v for k, v in paper.items() if k != "features"
        }
    assert actor_critic["agent"]["critic"] == "critic"
    assert {k: v for k, v in actor_critic.items() if k != "agent"} == {
        k: v for k, v in paper.items() if k != "agent"
    }


def test_launcher_presets_compose():
    for launcher in ("local", "joblib", "submitit_local", "slurm"):
        with initialize_config_dir(str(CONF), version_base="1.3"):
            cfg = compose(
                "config", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True
            )
        assert "_target_" in cfg.hydra.launcher


# -- bad overrides --------------------------------------------------------------------------


def test_misspelt_key_names_the_full_key():
    with pytest.raises(ConfigCompositionException) as info:
        make_cfg("trainer.episodez=5")
    assert "trainer.episodez" in str(info.value) + str(info.value.__cause__)


def test_wrong_type_names_the_key_and_expected_type():
    with pytest.raises(ConfigCompositionException) as info:
        make_cfg("trainer.episodes=many")
    message = str(info.value) + str(info.value.__cause__)
    assert "trainer.episodes" in message and "int" in message.lower()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("trainer.episodes=-5", "trainer.episodes must be an integer >= 1, got -5"),
        ("trainer.trials=0", "trainer.trials must be an integer >= 1"),
        ("trainer.k=-1", "trainer.k must be an integer >= 0"),
        ("trainer.episode_step_cap=0", "trainer.episode_step_cap must be an integer >= 1 or null"),
        ("env.id=NoSuchEnv-v0", "env.id: unknown Gymnasium environment id 'NoSuchEnv-v0'"),
        (
            "network.nodes.features.module._target_=coagents.units.QLambdo",
            "network.nodes.features.module._target_: 'coagents.units.QLambdo' is not one of the "
            "project's classes; did you mean 'coagents.units.QLambda'?",
        ),
        ("device=cuda:7" if not torch.cuda.is_available() else "device=tpu", "device"),
        ("trainer.resume=/no/such/run", "trainer.resume: no checkpoint at /no/such/run"),
    ],
)
def test_bad_values_fail_validation_naming_the_key(override, message):
    cfg = make_cfg(override)
    with pytest.raises(ConfigError, match=message.replace("(", "\\(").replace(")", "\\)")):
        validate(cfg)


def test_bad_node_argument_names_the_node():
    cfg = make_cfg("network=paper_cn", "+network.nodes.agent.module.alphaa=0.1", "trainer.trials=1")
    validate(cfg)
    vec = build_env(cfg)
    with pytest.raises(ConfigError, match="alphaa"):
        build_learner(cfg, vec)
