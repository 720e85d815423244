# @package _global_
# Sensitivity of the paper network to the learners' discount gamma (0.97; the
# features', critic's, agent's and primitives' together: sensitivity.yaml ties
# them to the critic's), both tasks, 8 trials each (base: sensitivity.yaml,
# fresh seed 3). The multiplier acts on the horizon 1 - gamma
# (gamma = 1 - m (1 - 0.97)): x 1/4 (0.9925), 1/2 (0.985), 2 (0.94), 4 (0.88).
# Not run, to fit the sweep into a few hours of one core: the tuning record's
# 0.99 (x 1/3, the untuned value), 0.98 (x 2/3) and 0.95 (x 5/3), which lie
# between two multipliers run here.
#   python train.py -m +experiment=sensitivity_gamma threads=1
defaults:
  - sensitivity

name: sensitivity_gamma
hydra:
  sweeper:
    params:
      network.nodes.critic.module.gamma: 0.9925,0.985,0.94,0.88
