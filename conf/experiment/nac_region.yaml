# @package _global_
# The NAC search we ran for the README's comparison: the region of the paper's
# grid with the shortest update interval (the paper's epsilon = 3000 steps, so a
# trial makes ~30 policy updates in its budget), step sizes 0.1 and 1, no or
# strong forgetting, a short and a long trace; gamma = 0.99 (8 jobs x 3 trials,
# each trial stopped after 100,000 steps):
#   python train.py -m +experiment=nac_region hydra/launcher=local
#   python -m coagents.baselines.sweep multirun/<date>/<time>-nac_region --last 5
defaults:
  - override /baseline: nac
  - override /logger: quiet

name: nac_region
trainer:
  trials: 3
  episodes: 2000
  trial_step_cap: 100000
  failure_steps: 1000000
  checkpoint_every: 1000
baseline:
  update_every: 3000
hydra:
  sweeper:
    params:
      baseline.alpha: 0.1,1.0
      baseline.beta: 0,0.9
      baseline.lam: 0.5,0.9
