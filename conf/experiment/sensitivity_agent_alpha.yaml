# @package _global_
# Sensitivity of the paper network to the agent's step size (0.3), both tasks,
# 8 trials each (base: sensitivity.yaml, fresh seed 3): x 1/4, 1/2, 2, 4.
# Not run, to fit the sweep into a few hours of one core: the tuning record's
# 0.1 (x 1/3, the untuned value), which lies between two multipliers run here.
#   python train.py -m +experiment=sensitivity_agent_alpha threads=1
defaults:
  - sensitivity

name: sensitivity_agent_alpha
hydra:
  sweeper:
    params:
      network.nodes.agent.module.alpha: 0.075,0.15,0.6,1.2
