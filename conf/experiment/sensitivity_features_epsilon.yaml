# @package _global_
# Sensitivity of the paper network to the features' exploration-rate range
# LogUniform(1e-4, 0.01), both ends multiplied, both tasks, 8 trials each
# (base: sensitivity.yaml, fresh seed 3): x 1/4, 1/2, 2, 4 and the untuned
# LogUniform(1e-3, 0.1) (x 10). Not run, to fit the sweep into a few hours of
# one core: the tuning record's LogUniform(3e-4, 0.03) (x 3), which lies
# between two multipliers run here.
#   python train.py -m +experiment=sensitivity_features_epsilon threads=1
defaults:
  - sensitivity

name: sensitivity_features_epsilon
hydra:
  sweeper:
    params:
      network.nodes.features.module.epsilon: "{low:2.5e-5,high:2.5e-3},{low:5e-5,high:5e-3},{low:2e-4,high:2e-2},{low:4e-4,high:4e-2},{low:1e-3,high:1e-1}"
