# @package _global_
# NAC for the README's Figure 2 comparison: 20 trials (the paper's count) with
# the best parameters of +experiment=nac_region (see docs/baselines.md), each
# trial stopped after 300,000 steps; the paper's failure rule (no episode
# completed in 1,000,000 steps) cannot trigger within that budget, so trials
# that complete no episode are reported as step-capped.
#   python train.py +experiment=nac_fig2 threads=2
defaults:
  - override /baseline: nac
  - override /logger: quiet

name: nac_fig2
baseline:
  alpha: 1.0
  beta: 0.9
  lam: 0.9
  update_every: 3000
trainer:
  trials: 20
  episodes: 2000
  trial_step_cap: 300000
  failure_steps: 1000000
  checkpoint_every: 1000
