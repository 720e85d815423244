# @package _global_
# A reduced NAC search (24 jobs of 5 trials x 500 episodes): forgetting off or
# strong, three step sizes, little or much trace, the paper's shortest and a
# middle update interval; NAC's gamma = 0.99 (the room shapes with 1.0).
#   python train.py -m +experiment=nac_grid_small hydra/launcher=local
defaults:
  - override /baseline: nac
  - override /logger: quiet

name: nac_grid_small
trainer:
  trials: 5
  episodes: 500
  failure_steps: 1000000
  checkpoint_every: 100
hydra:
  sweeper:
    params:
      baseline.beta: 0,0.9
      baseline.alpha: 0.01,0.1,1.0
      baseline.lam: 0,0.9
      baseline.update_every: 3000,10000
