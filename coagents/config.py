"""Structured config schemas for ``train.py`` and the checks run before training.

Hydra composes ``conf/config.yaml`` on top of the :class:`Config` schema
registered here, so a misspelt key or a value of the wrong type fails at
composition with the key's full name. :func:`validate` then checks ranges,
the environment id, the device and every ``_target_`` (importable?), each
error naming the full key, before anything is built or trained.

Only ``train.py`` and this module know Hydra exists; the rest of the toolkit
is plain Python.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from coagents.vector_env import check_env_id


@dataclass
class EnvConfig:
    """``env/``: which Gymnasium id to run, and how."""

    id: str = MISSING
    kwargs: dict[str, Any] = field(default_factory=dict)
    #: bounds for bases over unbounded observations (e.g. CartPole's velocities)
    obs_low: list[float] | None = None
    obs_high: list[float] | None = None
    #: create the env with render_mode="rgb_array" (for the periodic TensorBoard frame)
    render: bool = False
    #: initial Q-values for value-based agents of generic networks: an optimistic
    #: guess of the return drives early exploration (CartPole: +1 per step)
    optimistic_value: float = 0.0


@dataclass
class TrainerConfig:
    """``trainer/``: APCA, budget, trials, caps and checkpoints."""

    k: int = 0
    episodes: int = 100
    trials: int = 1
    episode_step_cap: int | None = None
    failure_steps: int | None = 1_000_000
    trial_step_cap: int | None = None
    checkpoint_every: int = 0
    stop_after_episodes: int | None = None
    resume: str | None = None


@dataclass
class LoggerConfig:
    """``logger/``: TensorBoard, progress bar and what to log how often."""

    tensorboard: bool = True
    progress: bool = True
    histogram_every: int = 50
    image_every: int = 100
    flush_secs: float = 2.0
    primitives_node: str | None = "primitives"


@dataclass
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    network: Any = MISSING
    #: a baseline learner (conf/baseline/); when set, it is trained instead of the network
    baseline: Any = None
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    device: str = "cpu"
    threads: int = 1
    name: str = "run"


def _run_name(network: str, baseline, env: str) -> str:
    """``<learner>-<env>``: the baseline's name when one is trained, else the network's."""
    learner = baseline if baseline not in (None, "null", "None") else network
    return f"{learner}-{env}"


def register_configs() -> None:
    """Register the schema and the ``run_name`` resolver (idempotent)."""
    ConfigStore.instance().store(name="base_config", node=Config)
    if not OmegaConf.has_resolver("run_name"):
        OmegaConf.register_new_resolver("run_name", _run_name)


# -- checks -------------------------------------------------------------------------------


class ConfigError(ValueError):
    """A config value that cannot work; the message names the full key."""


def _at_least(cfg: DictConfig, key: str, low: int, optional: bool = False) -> None:
    value = OmegaConf.select(cfg, key)
    if value is None and optional:
        return
    if value is None or value < low:
        extra = " or null" if optional else ""
        raise ConfigError(f"{key} must be an integer >= {low}{extra}, got {value!r}")


def validate(cfg: DictConfig) -> None:
    """Check ranges, the env id, the device and every ``_target_``; raise :class:`ConfigError`."""
    _at_least(cfg, "trainer.k", 0)
    _at_least(cfg, "trainer.episodes", 1)
    _at_least(cfg, "trainer.trials", 1)
    _at_least(cfg, "trainer.episode_step_cap", 1, optional=True)
    _at_least(cfg, "trainer.failure_steps", 1, optional=True)
    _at_least(cfg, "trainer.trial_step_cap", 1, optional=True)
    _at_least(cfg, "trainer.checkpoint_every", 0)
    _at_least(cfg, "trainer.stop_after_episodes", 1, optional=True)
    _at_least(cfg, "logger.histogram_every", 0)
    _at_least(cfg, "logger.image_every", 0)
    _at_least(cfg, "threads", 1)
    if cfg.logger.flush_secs < 0:
        raise ConfigError(f"logger.flush_secs must be >= 0, got {cfg.logger.flush_secs}")
    try:
        check_env_id(cfg.env.id)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    for bound in ("obs_low", "obs_high"):
        if (cfg.env[bound] is None) != (
            cfg.env["obs_high" if bound == "obs_low" else "obs_low"] is None
        ):
            raise ConfigError("env.obs_low and env.obs_high must be given together")
    try:
        device = torch.device(cfg.device)
    except RuntimeError as error:
        raise ConfigError(f"device: {error}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device!r} but CUDA is not available on this machine")
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(f"device must be 'cpu' or 'cuda[:N]', got {cfg.device!r}")
    if cfg.trainer.resume is not None:
        checkpoint = Path(cfg.trainer.resume) / "checkpoint.pt"
        if not checkpoint.is_file():
            raise ConfigError(f"trainer.resume: no checkpoint at {checkpoint}")
    check_targets(cfg.network, "network")
    if cfg.get("baseline") is not None:
        check_targets(cfg.baseline, "baseline")


def check_targets(node, key: str) -> None:
    """Import every ``_target_`` under ``node``; raise naming the key, target and import error."""
    from hydra._internal.utils import _locate

    if isinstance(node, DictConfig):
        target = node.get("_target_")
        if target is not None:
            try:
                _locate(target)
            except Exception as error:  # ImportError, AttributeError, ...
                raise ConfigError(f"{key}._target_: cannot import {target!r}: {error}") from None
        for child_key, child in node.items_ex(resolve=False):
            check_targets(child, f"{key}.{child_key}")
    elif isinstance(node, ListConfig):
        for index, child in enumerate(node):
            check_targets(child, f"{key}[{index}]")
