# The root config. `python train.py` trains the paper's coagent network on the
# LIDAR room for a short budget; see conf/experiment/ for the paper's presets.
defaults:
  - base_config          # the structured schema (coagents/config.py)
  - env: lidar_room      # each env config selects the network that fits it (network=... overrides)
  - baseline: null       # baseline=ks / baseline=nac train a baseline instead (unknown names fail)
  - trainer: default
  - logger: default
  - override hydra/job_logging: stdout   # train.py copies the console into train.log itself
  - _self_

# <learner>-<env id>, e.g. paper_cn-LidarRoom-v0 (coagents.config._run_name)
name: ${run_name:}
seed: 0
device: cpu
# torch intra-op threads; 1 is fastest for the small tensors of one trial and
# lets a sweep run one job per core.
threads: 1

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}-${name}
  sweep:
    # (the sweep's name in every job, also where a job's own name differs: coagents.config)
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}-${sweep_name:${name}}
    subdir: ${hydra:job.num}-${hydra:job.override_dirname}
  # train.py writes .hydra/ itself once the config has passed its checks, so a
  # config error leaves nothing behind and a resume overwrites nothing.
  output_subdir: null
  callbacks:
    run_dir_watch:
      _target_: coagents.hydra_callbacks.RunDirWatch
    sweep_report:
      _target_: coagents.hydra_callbacks.SweepReport
  job:
    config:
      override_dirname:
        exclude_keys: [trainer.resume, logger.progress]
