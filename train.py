"""Train a coagent network (or a baseline) with Hydra: ``python train.py [overrides]``.

    python train.py                                   # the paper's network on LidarRoom-v0
    python train.py env=lidar_room_modified trainer.trials=30 trainer.episodes=2000
    python train.py +experiment=paper_fig2            # a whole preset
    python train.py -m seed=0,1,2 trainer.k=0,1       # a sweep (see conf/hydra/launcher)
    python train.py trainer.resume=outputs/2026-12-12/10-00-00   # continue a run

Every output (config, TensorBoard events, metrics.jsonl, checkpoint.pt,
summary.json) goes to the run directory Hydra prints. In a sweep, a job that
fails (bad config, divergence) writes ``error.txt`` in its directory and the
sweep goes on with the other jobs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict

from coagents.config import ConfigError, register_configs, validate
from coagents.experiment import run_experiment
from coagents.trainer import DivergenceError

register_configs()


def resumed_config(cfg: DictConfig) -> DictConfig:
    """The config of the run being resumed, with this call's run-control settings."""
    saved = OmegaConf.load(Path(cfg.trainer.resume) / ".hydra" / "config.yaml")
    with open_dict(saved):
        saved.trainer.resume = cfg.trainer.resume
        saved.trainer.stop_after_episodes = cfg.trainer.stop_after_episodes
        saved.logger.progress = cfg.logger.progress
    return saved


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    try:
        validate(cfg)
        resume = cfg.trainer.resume is not None
        if resume:
            cfg = resumed_config(cfg)
            run_dir = Path(cfg.trainer.resume)
        else:
            run_dir = Path(HydraConfig.get().runtime.output_dir)
        print(
            f"[train] {cfg.name}: {cfg.trainer.trials} trial(s) x {cfg.trainer.episodes} "
            f"episodes of {cfg.env.id} on {cfg.device}, APCA k={cfg.trainer.k}, seed {cfg.seed}"
        )
        print(f"[train] {'resuming' if resume else 'writing'} {run_dir}")
        summary = run_experiment(cfg, run_dir, resume=resume)
    except (ConfigError, DivergenceError) as error:
        kind = "config error" if isinstance(error, ConfigError) else "diverged"
        print(f"[train] {kind}: {error}", file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            # Record the failure in the job's directory and let the sweep go on
            # (the basic launcher would otherwise stop at the first failed job).
            job_dir = Path(HydraConfig.get().runtime.output_dir)
            (job_dir / "error.txt").write_text(f"{kind}: {error}\n")
            return None
        sys.exit(2 if isinstance(error, ConfigError) else 3)
    failed = summary["failed_trials"]
    print(
        f"[train] done: {summary['global_step']} steps in {summary['wall_seconds']:.1f} s "
        f"({summary['trial_steps_per_second']:.0f} trial-steps/s); "
        f"failed trials: {failed or 'none'}; outputs in {run_dir}"
    )
    print(f"[train] plot it: python -m coagents.plot {run_dir}")
    return None


if __name__ == "__main__":
    main()
