# @package _global_
# Sensitivity of the paper network to the primitives' step size (2), both
# tasks, 8 trials each (base: sensitivity.yaml, fresh seed 3): x 1/4, 1/2
# (1, the untuned value), 2 (4, also tried in tuning), 4 and 10 (x 5, beyond
# the record's largest, 5). Not run, to fit the sweep into a few hours of one
# core: the record's 1.5, 3 and 5, which lie between multipliers run here.
#   python train.py -m +experiment=sensitivity_primitives_alpha threads=1
defaults:
  - sensitivity

name: sensitivity_primitives_alpha
hydra:
  sweeper:
    params:
      network.nodes.primitives.module.alpha: 0.5,1,4,8,10
