# @package _global_
# Sensitivity of the paper network to the features' step-size range
# LogUniform(1e-5, 1e-3), both ends multiplied, both tasks, 8 trials each
# (base: sensitivity.yaml, fresh seed 3): x 1/4, 1/2, 2, 4 and the tuning
# record's LogUniform(1e-4, 0.01) (x 10) and the untuned LogUniform(1e-3, 0.1)
# (x 100). Not run: the record's LogUniform(1e-5, 0.01), which widens the
# range instead of moving it.
#   python train.py -m +experiment=sensitivity_features_alpha threads=1
defaults:
  - sensitivity

name: sensitivity_features_alpha
hydra:
  sweeper:
    params:
      network.nodes.features.module.alpha: "{low:2.5e-6,high:2.5e-4},{low:5e-6,high:5e-4},{low:2e-5,high:2e-3},{low:4e-5,high:4e-3},{low:1e-4,high:1e-2},{low:1e-3,high:1e-1}"
