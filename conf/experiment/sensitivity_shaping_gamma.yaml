# @package _global_
# Sensitivity of the paper network to the discount of the environment's
# shaping reward F = gamma Phi(s') - Phi(s) (env.kwargs.gamma = 1), both tasks,
# 8 trials each (base: sensitivity.yaml, fresh seed 3): the learners' 0.97 and
# the untuned 0.99. No multiplier: 1 - gamma is 0 at the tuned value, so these
# settings are in the table, not in the figure. (The 30-trial comparison at
# 0.97: docs/paper_network.md, "The shaping discount".)
#   python train.py -m +experiment=sensitivity_shaping_gamma threads=1
defaults:
  - sensitivity

name: sensitivity_shaping_gamma
hydra:
  sweeper:
    params:
      env.kwargs.gamma: 0.97,0.99
