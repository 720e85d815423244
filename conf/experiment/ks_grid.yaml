# @package _global_
# The paper's K&S parameter search (Section 8), as a Hydra sweep:
#   python train.py -m +experiment=ks_grid hydra/launcher=local      # joblib, 2 jobs at a time
#   python train.py -m +experiment=ks_grid hydra/launcher=slurm hydra.launcher.partition=cpu
# t x eta x epsilon x basis = 11 x 8 x 8 x 9 = 6336 jobs. The basis axis is the
# paper's {uncoupled Fourier, uncoupled polynomial} x n in {0, 1, 2, 3} plus the
# identity basis, written "kind:n" so the identity basis (which has no order)
# is not run four times. Each job runs 20 trials x 10000 episodes (the paper's
# K&S curve); trials finishing no episode in 10^6 steps fail (trainer.failure_steps).
# Rank the finished jobs: python -m coagents.baselines.sweep multirun/<date>/<time>-ks_grid
# This is the paper's year of CPU time: see ks_grid_small for a reduced search.
defaults:
  - override /baseline: ks
  - override /logger: quiet

name: ks_grid
trainer:
  trials: 20
  episodes: 10000
  failure_steps: 1000000
  checkpoint_every: 1000
hydra:
  sweeper:
    params:
      baseline.t: 1,2,5,10,50,100,200,500,1000,2000,5000
      baseline.eta: 0.001,0.01,0.1,0.2,0.5,1,2,5
      baseline.epsilon: 0.001,0.01,0.1,0.2,0.5,1,2,5
      baseline.basis: identity,fourier:0,fourier:1,fourier:2,fourier:3,polynomial:0,polynomial:1,polynomial:2,polynomial:3
