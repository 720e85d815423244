# @package _global_
# Sensitivity of the paper network to the agent's exploration rate epsilon
# (0.01), both tasks, 8 trials each (base: sensitivity.yaml, fresh seed 3):
# x 1/4, 1/2, 2, 4 and the tuning record's 0.05 (x 5, the untuned value).
# Not run, to fit the sweep into a few hours of one core: the record's 0.03
# (x 3), which lies between two multipliers run here.
#   python train.py -m +experiment=sensitivity_agent_epsilon threads=1
defaults:
  - sensitivity

name: sensitivity_agent_epsilon
hydra:
  sweeper:
    params:
      network.nodes.agent.module.epsilon: 0.0025,0.005,0.02,0.04,0.05
