"""From a composed config to a finished run: the glue ``train.py`` calls.

Builds the trials' environments, instantiates the learner from its
``_target_`` config, sets it up for the spaces and the number of trials, and
hands both to the :class:`~coagents.trainer.Trainer`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from coagents.config import ConfigError
from coagents.trainer import Trainer, TrainerSettings
from coagents.vector_env import make_vector_env


def build_learner(cfg: DictConfig, env) -> Any:
    """Instantiate the learner and set it up for ``env`` and ``cfg.trainer.trials``.

    The learner is ``cfg.baseline`` when one is selected (``baseline=ks``),
    else ``cfg.network``; either must offer ``setup(observation_space,
    action_space, batch_size=, seed=, device=)`` returning a set-up learner.
    """
    key = "baseline" if cfg.get("baseline") is not None else "network"
    try:
        learner = instantiate(cfg[key], _convert_="all")
    except InstantiationException as error:
        raise ConfigError(f"{key}: {error}") from None
    try:
        return learner.setup(
            env.single_observation_space,
            env.single_action_space,
            batch_size=cfg.trainer.trials,
            seed=cfg.seed,
            device=cfg.device,
        )
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{key}: {error}") from None


def build_env(cfg: DictConfig):
    kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    try:
        return make_vector_env(
            cfg.env.id,
            cfg.trainer.trials,
            device=cfg.device,
            max_episode_steps=cfg.trainer.episode_step_cap,
            render=cfg.env.render,
            kwargs=kwargs,
        )
    except (TypeError, ValueError) as error:
        raise ConfigError(f"env (id={cfg.env.id!r}, kwargs={kwargs}): {error}") from None


def run_experiment(cfg: DictConfig, run_dir: str | Path, resume: bool = False) -> dict:
    """Build everything from ``cfg`` (already validated) and train; returns the summary."""
    torch.set_num_threads(cfg.threads)
    # Eligibility traces decay geometrically; as denormal floats they would make
    # every update tens of times slower on x86 CPUs.
    torch.set_flush_denormal(True)
    env = build_env(cfg)
    learner = build_learner(cfg, env)
    settings = TrainerSettings(
        episodes=cfg.trainer.episodes,
        episode_step_cap=cfg.trainer.episode_step_cap,
        failure_steps=cfg.trainer.failure_steps,
        trial_step_cap=cfg.trainer.trial_step_cap,
        checkpoint_every=cfg.trainer.checkpoint_every,
        stop_after_episodes=cfg.trainer.stop_after_episodes,
        histogram_every=cfg.logger.histogram_every,
        image_every=cfg.logger.image_every,
        progress=cfg.logger.progress,
        primitives_node=cfg.logger.primitives_node,
    )
    trainer = Trainer(
        learner,
        env,
        run_dir,
        settings,
        seed=cfg.seed,
        tensorboard=cfg.logger.tensorboard,
        flush_secs=cfg.logger.flush_secs,
    )
    try:
        hparams = {
            "env": cfg.env.id,
            "learner": cfg.name,
            "seed": cfg.seed,
            "trials": cfg.trainer.trials,
            "episodes": cfg.trainer.episodes,
            "apca_k": cfg.trainer.k,
        }
        return trainer.run(resume=resume, config_text=OmegaConf.to_yaml(cfg), hparams=hparams)
    finally:
        env.close()
