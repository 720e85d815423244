# The root config. `python train.py` trains the paper's coagent network on the
# LIDAR room for a short budget; see conf/experiment/ for the paper's presets.
defaults:
  - base_config          # the structured schema (coagents/config.py)
  - env: lidar_room
  - network: paper_cn
  - optional baseline: null   # baseline=ks / baseline=nac train a baseline instead
  - trainer: default
  - logger: default
  - _self_

name: ${run_name:${hydra:runtime.choices.network},${hydra:runtime.choices.baseline},${hydra:runtime.choices.env}}
seed: 0
device: cpu
# torch intra-op threads; 1 is fastest for the small tensors of one trial and
# lets a sweep run one job per core.
threads: 1

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}-${name}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}-${name}
    subdir: ${hydra:job.num}-${hydra:job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [trainer.resume, logger.progress]
