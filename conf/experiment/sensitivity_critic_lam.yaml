# @package _global_
# Sensitivity of the paper network to the critic's lambda (0.9), both tasks,
# 8 trials each (base: sensitivity.yaml, fresh seed 3). A multiplier of lambda
# itself is meaningless near 1; it acts on 1 - lambda (lambda = 1 - m (1 - 0.9)):
# x 1/4 (0.975), 1/2 (0.95), 2 (0.8, also the tuning record's) and 4 (0.6).
#   python train.py -m +experiment=sensitivity_critic_lam threads=1
defaults:
  - sensitivity

name: sensitivity_critic_lam
hydra:
  sweeper:
    params:
      network.nodes.critic.module.lam: 0.975,0.95,0.8,0.6
