"""Configs build only allowed targets: new runs, resumed runs, Hydra's own settings (issue 15.1)."""

from __future__ import annotations

import sys

import pytest
import torch
from omegaconf import OmegaConf

from coagents.errors import ConfigError
from coagents.hydra_check import check_hydra_node
from coagents.safe_instantiate import AllowList, check_targets, project_targets, safe_instantiate
from coagents.units import QLambda
from tests.helpers import train

CARTPOLE = ["env=cartpole", "logger.progress=false", "trainer.trials=2"]


def test_the_projects_classes_are_allowed_under_both_names():
    allow = AllowList()
    assert allow.resolve("coagents.units.QLambda", "k") is QLambda
    assert allow.resolve("coagents.units.q_lambda.QLambda", "k") is QLambda
    for name in ("coagents.nodes.Multiplexer", "coagents.hyper.LogUniform",
                 "coagents.baselines.KohlStone", "coagents.generic.GenericNetwork",
                 "coagents.network.CoagentNetwork", "coagents.bases.Basis"):  # fmt: skip
        assert name in project_targets(), name
    unit = safe_instantiate(
        {"_target_": "coagents.units.QLambda", "n_units": 2, "n_actions": 3}, "network"
    )
    assert isinstance(unit, QLambda)


@pytest.mark.parametrize(
    "target",
    ["torch.load", "os.system", "builtins.eval", "coagents.units.q_lambda.torch.load",
     "subprocess.Popen"],
)  # fmt: skip
def test_other_targets_are_refused_naming_the_key_and_how_to_allow(target):
    with pytest.raises(ConfigError) as info:
        check_targets({"a": {"b": {"_target_": target, "f": "x"}}}, "network")
    message = str(info.value)
    assert message.startswith("network.a.b._target_:") and repr(target) in message
    assert "COAGENTS_ALLOW_TARGETS" in message or "project's classes" in message


def test_a_refused_target_is_not_even_imported(tmp_path, monkeypatch):
    (tmp_path / "h2_marker_module.py").write_text(
        f"open({str(tmp_path / 'imported')!r}, 'w').close()\nclass Unit: pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match="not an allowed target"):
        check_targets({"_target_": "h2_marker_module.Unit"}, "network")
    assert not (tmp_path / "imported").exists() and "h2_marker_module" not in sys.modules
    # listed explicitly, it is allowed (exactly, or by its package)
    assert AllowList(("h2_marker_module.Unit",)).resolve("h2_marker_module.Unit", "k")
    assert AllowList(("h2_marker_module.*",)).resolve("h2_marker_module.Unit", "k")
    sys.modules.pop("h2_marker_module", None)


def test_a_package_pattern_does_not_reach_through_module_attributes():
    allow = AllowList(("json.*",))
    assert allow.resolve("json.decoder.JSONDecoder", "k")
    with pytest.raises(ConfigError, match="not defined in the allowed package 'json'"):
        allow.resolve("json.decoder.re.compile", "k")  # json.decoder imports re


def test_the_environment_variable_and_bad_entries(monkeypatch):
    allow = AllowList.from_sources(["a.B"], environ={"COAGENTS_ALLOW_TARGETS": "c.*, d.E"})
    assert allow.extra == ("c.*", "d.E", "a.B")
    with pytest.raises(ConfigError, match="allow_targets: 'a b' is not a dotted name"):
        AllowList(("a b",))


def test_interpolated_targets_are_checked_after_resolution():
    cfg = OmegaConf.create({"evil": "torch.load", "network": {"_target_": "${evil}"}})
    with pytest.raises(ConfigError, match="'torch.load' is not an allowed target"):
        check_targets(cfg.network, "network")


def test_hydra_settings_from_a_config_file_are_checked():
    with pytest.raises(ConfigError, match="hydra.callbacks.evil._target_: 'os.system'"):
        check_hydra_node({"callbacks": {"evil": {"_target_": "os.system", "command": "x"}}})
    check_hydra_node({"callbacks": {"ok": {"_target_": "coagents.hydra_callbacks.SweepReport"}}})
    nested = {"launcher": {"_target_": "hydra_plugins.x.Launcher", "a": {"_target_": "os.system"}}}
    with pytest.raises(ConfigError, match="hydra.launcher.a._target_"):
        check_hydra_node(nested)
    logging_cfg = {"job_logging": {"handlers": {"h": {"class": "subprocess.Popen", "args": "x"}}}}
    with pytest.raises(ConfigError, match="hydra.job_logging.handlers.h.class"):
        check_hydra_node(logging_cfg)
    with pytest.raises(ConfigError, match=r"hydra.job_logging.filters.f.\(\)"):
        check_hydra_node({"job_logging": {"filters": {"f": {"()": "os.system"}}}})
    check_hydra_node({"job_logging": {"handlers": {"h": {"class": "logging.StreamHandler"}}}})
    for sends in ("logging.handlers.SocketHandler", "logging.handlers.HTTPHandler"):  # elsewhere
        with pytest.raises(ConfigError, match=f"hydra.job_logging.handlers.h.class: '{sends}'"):
            check_hydra_node({"job_logging": {"handlers": {"h": {"class": sends}}}})
    with pytest.raises(ConfigError, match="hydra.job.env_set.LD_PRELOAD"):
        check_hydra_node({"job": {"env_set": {"LD_PRELOAD": "/tmp/x.so"}}})


# -- end to end -------------------------------------------------------------------------------
class Payload:
    """Unpickling this (with weights_only=False) writes the marker file."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_resuming_a_crafted_run_directory_runs_no_code(tmp_path):
    run = tmp_path / "run"
    train(*CARTPOLE, "trainer.episodes=2", "trainer.stop_after_episodes=1", f"hydra.run.dir={run}")
    marker = tmp_path / "PWNED"
    torch.save(Payload(str(marker)), tmp_path / "evil.pt")
    config = run / ".hydra" / "config.yaml"
    saved = OmegaConf.load(config)
    saved.network = {
        "_target_": "torch.load",
        "f": str(tmp_path / "evil.pt"),
        "weights_only": False,
    }
    OmegaConf.save(saved, config)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    result = train(f"trainer.resume={run}", check=False)
    assert result.returncode == 2, result.stderr
    assert "network._target_: 'torch.load' is not an allowed target" in result.stderr
    assert "Traceback" not in result.stderr
    assert not marker.exists()
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    # nested inside an allowed target, and the os.system Hydra's own list stops
    saved.network = {
        "_target_": "coagents.generic.GenericNetwork",
        "features": {"alpha": {"_target_": "os.system", "command": f"touch {marker}"}},
    }
    OmegaConf.save(saved, config)
    result = train(f"trainer.resume={run}", check=False)
    assert result.returncode == 2 and "network.features.alpha._target_: 'os.system'" in (
        result.stderr
    )
    assert not marker.exists()


def test_a_shared_experiment_file_cannot_run_code_in_a_new_run(tmp_path):
    experiment = tmp_path / "conf" / "experiment"
    experiment.mkdir(parents=True)
    marker = tmp_path / "PWNED"
    (experiment / "shared.yaml").write_text(
        f"# @package _global_\nnetwork: {{_target_: builtins.open, file: {marker}, mode: w}}\n"
    )
    (experiment / "hook.yaml").write_text(
        "# @package _global_\n"
        f"hydra: {{callbacks: {{x: {{_target_: builtins.open, file: {marker}, mode: w}}}}}}\n"
    )
    (experiment / "self_allow.yaml").write_text(
        "# @package _global_\nallow_targets: [builtins.open]\n"
        f"network: {{_target_: builtins.open, file: {marker}, mode: w}}\n"
    )
    for name, message in (
        ("shared", "network._target_: 'builtins.open' is not an allowed target"),
        ("hook", "hydra.callbacks.x._target_: 'builtins.open' is not an allowed target"),
        ("self_allow", "allow_targets is set in a config file"),
    ):
        result = train(
            "--config-dir", str(tmp_path / "conf"), f"+experiment={name}",
            f"hydra.run.dir={tmp_path / name}", check=False,
        )  # fmt: skip
        assert result.returncode == 2 and message in result.stderr, result.stderr
        assert not marker.exists() and not (tmp_path / name).exists()
