# @package _global_
# Sensitivity of the paper network to the critic's step size (0.03), both
# tasks, 8 trials each (base: sensitivity.yaml, fresh seed 3): x 1/4, 1/2, 2,
# 4 and the tuning record's 0.3 (x 10). Not run, to fit the sweep into a few
# hours of one core: the record's 0.01 (x 1/3) and 0.1 (x 10/3, the untuned
# value), which lie between two multipliers run here.
#   python train.py -m +experiment=sensitivity_critic_alpha threads=1
defaults:
  - sensitivity

name: sensitivity_critic_alpha
hydra:
  sweeper:
    params:
      network.nodes.critic.module.alpha: 0.0075,0.015,0.06,0.12,0.3
