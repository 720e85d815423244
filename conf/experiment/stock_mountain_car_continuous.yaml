# @package _global_
# MountainCarContinuous-v0 with the generic coagent network and this env's shipped settings
# (conf/env/mountain_car_continuous.yaml): 8 trials of 100,000 env steps each, a greedy evaluation
# (10 episodes per trial on a separate env) every 10 episodes of the slowest
# trial and at the end. The README's stock-task row; docs/stock_tasks.md.
#   python train.py +experiment=stock_mountain_car_continuous                   # the learner
#   python train.py +experiment=stock_mountain_car_continuous baseline=random   # the random policy
#   python -m coagents.stock_report RUN_DIRS... --out docs/results/stock
# MountainCarContinuous-v0: -0.1 a^2 per step, +100 at the flag, at most 999 steps.
# seed 2: the settings were tuned on seed 0, so the reported runs use a fresh seed
# (seed 1 reported the first settings, with a learned sigma: docs/stock_tasks.md).
defaults:
  - override /env: mountain_car_continuous

name: stock_mountain_car_continuous
seed: 2
trainer:
  trials: 8
  episodes: 1000000        # never reached: the step budget ends each trial
  trial_step_cap: 100000   # the budget: env steps per trial
  eval_every: 10
  eval_episodes: 10
  eval_step_cap: 10000
  checkpoint_every: 0      # a checkpoint at the end only
