"""Every shipped env config runs with the network that fits it; any Gymnasium id (issue 13.4)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import open_dict

from coagents.config import env_name, register_configs, validate
from coagents.errors import ConfigError
from coagents.experiment import build_env, build_learner
from coagents.safe_instantiate import AllowList
from tests.helpers import ROOT, train

register_configs()
ENVS = sorted(p.stem for p in (ROOT / "conf" / "env").glob("*.yaml") if p.stem != "gym")
NETWORK = {"lidar_room": "paper_cn", "lidar_room_modified": "paper_cn"}  # else generic


def composed(*overrides: str):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def task(cfg):
    """The config without its ``hydra`` node, as a job sees it."""
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def test_the_stock_env_configs_are_shipped():
    assert set(ENVS) >= {
        "cartpole", "acrobot", "mountain_car", "mountain_car_continuous", "pendulum",
        "lidar_room", "lidar_room_modified",
    }  # fmt: skip


@pytest.mark.parametrize("env", ENVS)
def test_each_env_config_selects_a_network_that_builds_and_steps(env):
    cfg = composed(f"env={env}", "trainer.trials=2")
    assert cfg.hydra.runtime.choices.network == NETWORK.get(env, "generic")
    cfg = task(cfg)
    validate(cfg)
    vec = build_env(cfg)
    learner = build_learner(cfg, vec)
    action = learner.act(vec.reset(seed=0))
    obs, reward, terminated, truncated = vec.step(action)[:4]
    learner.act(obs)
    vec.close()


def test_a_command_line_network_still_wins():
    assert composed("env=cartpole", "network=paper_cn").hydra.runtime.choices.network == "paper_cn"
    choices = composed("+experiment=cartpole").hydra.runtime.choices
    assert (choices.env, choices.network) == ("cartpole", "generic")


@pytest.mark.parametrize(
    ("overrides", "name"),
    [
        ((), "paper_cn-LidarRoom-v0"),
        (("env=acrobot", "env.id=MountainCar-v0"), "generic-MountainCar-v0"),
        (("env=gym", "env.id=MountainCar-v0"), "generic-MountainCar-v0"),
        (("env=gym", "env.id=my_pkg.envs:MyEnv-v3"), "generic-MyEnv-v3"),
        (("baseline=ks",), "ks-LidarRoom-v0"),
        (("+experiment=cartpole",), "cartpole"),
    ],
)
def test_the_run_is_named_after_the_learner_and_the_env_id(overrides, name):
    cfg = composed(*overrides)
    assert cfg.name == name
    assert str(cfg.hydra.run.dir).endswith(f"-{name}")
    assert str(cfg.hydra.sweep.dir).endswith(f"-{name}")  # issue 14.1: the sweep dir resolves


def test_env_names_are_directory_safe():
    assert env_name("ALE/Pong-v5") == "ALE-Pong-v5"
    assert env_name("pkg.mod:Thing-v0") == "Thing-v0"


def test_a_module_id_from_a_config_file_imports_nothing_unless_allowed(tmp_path, monkeypatch):
    (tmp_path / "h2_env_marker.py").write_text(
        f"open({str(tmp_path / 'imported')!r}, 'w').close()\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = task(composed("env=gym", "env.id=h2_env_marker:CartPole-v1"))
    with pytest.raises(ConfigError, match="would import module 'h2_env_marker'"):
        validate(cfg)
    assert not (tmp_path / "imported").exists()
    validate(cfg, AllowList(("h2_env_marker.*",)))  # allowed: imported, then CartPole-v1 found
    assert (tmp_path / "imported").exists()


def test_an_unknown_env_id_says_how_to_name_a_users_own_env(tmp_path, monkeypatch):
    """An id the user's module registers, typed bare, and a class given as ``module:Class``
    (an entry point) were both 'unknown Gymnasium environment id', with no word of
    ``module:Id`` or of registering the class."""
    (tmp_path / "h2_class_env.py").write_text(
        "from gymnasium.envs.classic_control import CartPoleEnv\n\n\n"
        "class MyEnv(CartPoleEnv):\n    pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    allow = AllowList(("h2_class_env.*",))
    with pytest.raises(ConfigError) as bare:
        validate(task(composed("env=gym", "env.id=H2Unregistered-v0")), allow)
    assert "is given as env.id=MODULE:H2Unregistered-v0, which imports MODULE first" in str(
        bare.value
    )
    with pytest.raises(ConfigError) as entry_point:
        validate(task(composed("env=gym", "env.id=h2_class_env:MyEnv")), allow)
    assert str(entry_point.value).endswith(
        "; h2_class_env.MyEnv is a class: env.id takes an id that h2_class_env registers, e.g. "
        "gymnasium.register('MyEnv-v0', entry_point='h2_class_env:MyEnv') in h2_class_env and "
        "env.id=h2_class_env:MyEnv-v0"
    )
    with pytest.raises(ConfigError) as version:  # a known env's other version: no hint
        validate(task(composed("env=gym", "env.id=CartPole-v9")), allow)
    assert "MODULE" not in str(version.value) and "provides versioned" in str(version.value)


USER_ENV = """
import gymnasium as gym
from gymnasium.envs.classic_control import CartPoleEnv

gym.register("H2User-v0", entry_point=CartPoleEnv, max_episode_steps=50)
"""


def test_a_users_module_id_trains_and_resumes_only_when_allowed(tmp_path):
    (tmp_path / "h2_user_env.py").write_text(USER_ENV)
    env = {"PYTHONPATH": str(tmp_path)}
    bounds = ["env.obs_low=[-2.4,-3,-0.21,-3.5]", "env.obs_high=[2.4,3,0.21,3.5]"]
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    train(
        "env=gym", "env.id=h2_user_env:H2User-v0", *bounds, "trainer.episodes=2",
        "trainer.stop_after_episodes=1", "logger.progress=false", cwd=cwd, env=env,
    )  # fmt: skip
    (run,) = Path(cwd, "outputs").glob("*/*")
    assert run.name.endswith("-generic-H2User-v0")
    # the saved config names the module, but a resume does not import it on its own
    result = train(f"trainer.resume={run}", env=env, check=False)
    assert result.returncode == 2 and "would import module 'h2_user_env'" in result.stderr
    allowed = {**env, "COAGENTS_ALLOW_TARGETS": "h2_user_env.*"}
    train(f"trainer.resume={run}", "logger.progress=false", env=allowed)
    assert (run / "summary.json").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("env", ENVS)
def test_python_train_py_env_x_runs_as_written(env, tmp_path):
    """``python train.py env=X`` with no other override (the default budget)."""
    result = train(f"env={env}", "logger.progress=false", cwd=tmp_path, check=False, timeout=3600)
    assert result.returncode == 0, result.stderr


def _needs_a_missing_package(**kwargs):
    import gymnasium as gym

    raise gym.error.DependencyNotInstalled(
        "Box2D is not installed, you can install it by run `pip install swig` followed by "
        '`pip install "gymnasium[box2d]"`'
    )


def _imports_a_missing_module(**kwargs):
    import h44_no_such_module  # noqa: F401


@pytest.mark.parametrize(
    ("entry_point", "said"),
    [
        (_needs_a_missing_package, 'pip install "gymnasium[box2d]"'),
        (_imports_a_missing_module, "No module named 'h44_no_such_module'"),
    ],
)
def test_an_env_whose_optional_package_is_missing_is_a_config_error(entry_point, said):
    """LunarLander-v3 without Box2D was a traceback through Hydra; now a config error that
    names env.id and keeps Gymnasium's word on what to install (train.py exits 2 on it)."""
    import gymnasium as gym

    env_id = f"H44{entry_point.__name__.title().replace('_', '')}-v0"
    gym.register(env_id, entry_point=entry_point)
    try:
        cfg = task(composed("env=gym", f"env.id={env_id}", "trainer.trials=2"))
        validate(cfg)
        with pytest.raises(ConfigError) as error:
            build_env(cfg)
    finally:
        gym.registry.pop(env_id)
    message = str(error.value)
    assert message.startswith(
        f"env.id={env_id!r}: the environment needs a package that is not installed: "
    )
    assert said in message
