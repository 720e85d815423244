# @package _global_
# A reduced K&S search (54 jobs of 5 trials x 2000 episodes) around the paper's
# grid: the three basis families at order 1, steps and perturbations a decade
# apart, and t from a few policies per dimension group to many.
#   python train.py -m +experiment=ks_grid_small hydra/launcher=local
# Episodes are cut at 20000 steps (the cut counts as an episode end, scored
# like any other) so early random-policy episodes cannot take a job hostage.
defaults:
  - override /baseline: ks
  - override /logger: quiet

name: ks_grid_small
trainer:
  trials: 5
  episodes: 2000
  episode_step_cap: 20000
  failure_steps: 1000000
  checkpoint_every: 500
hydra:
  sweeper:
    params:
      baseline.t: 10,100,1000
      baseline.eta: 0.1,1,5
      baseline.epsilon: 0.1,1
      baseline.basis: identity,fourier:1,polynomial:1
