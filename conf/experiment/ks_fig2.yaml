# @package _global_
# K&S for the README's Figure 2 comparison: 20 trials (the paper's count) with
# the best parameters of +experiment=ks_region (see docs/baselines.md), each
# trial stopped after 1,000,000 steps, episodes cut at 5,000 steps (a cut
# episode counts as 5,000 steps to goal, so the curve is a lower bound).
#   python train.py +experiment=ks_fig2 threads=2
defaults:
  - override /baseline: ks
  - override /logger: quiet

name: ks_fig2
baseline:
  t: 10
  eta: 1
  epsilon: 0.1
  basis: fourier
  order: 1
trainer:
  trials: 20
  episodes: 10000
  episode_step_cap: 5000
  trial_step_cap: 1000000
  checkpoint_every: 1000
