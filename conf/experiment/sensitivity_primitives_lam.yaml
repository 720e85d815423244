# @package _global_
# Sensitivity of the paper network to the primitives' lambda (0), both tasks,
# 8 trials each (base: sensitivity.yaml, fresh seed 3). The multiplier acts on
# 1 - lambda (lambda = 1 - m), so only m < 1 exists: x 1/2 (0.5), 1/4 (0.75)
# and 1/10 (0.9, the untuned value).
#   python train.py -m +experiment=sensitivity_primitives_lam threads=1
defaults:
  - sensitivity

name: sensitivity_primitives_lam
hydra:
  sweeper:
    params:
      network.nodes.primitives.module.lam: 0.5,0.75,0.9
