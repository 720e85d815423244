# @package _global_
# Acrobot-v1 with the generic coagent network and this env's shipped settings
# (conf/env/acrobot.yaml): 8 trials of 100,000 env steps each, a greedy evaluation
# (10 episodes per trial on a separate env) every 20 episodes of the slowest
# trial and at the end. The README's stock-task row; docs/stock_tasks.md.
#   python train.py +experiment=stock_acrobot                   # the learner
#   python train.py +experiment=stock_acrobot baseline=random   # the random policy
#   python -m coagents.stock_report RUN_DIRS... --out docs/results/stock
# Acrobot-v1: -1 per step until the tip swings above the bar, at most 500 steps.
# seed 1: the settings were tuned on seed 0, so the reported runs use a fresh seed.
defaults:
  - override /env: acrobot

name: stock_acrobot
seed: 1
trainer:
  trials: 8
  episodes: 1000000        # never reached: the step budget ends each trial
  trial_step_cap: 100000   # the budget: env steps per trial
  eval_every: 20
  eval_episodes: 10
  eval_step_cap: 10000
  checkpoint_every: 0      # a checkpoint at the end only
