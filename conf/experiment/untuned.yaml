# @package _global_
# The untuned starting point of the tuning record (docs/paper_network.md, "How
# the parameters were chosen", first row; conf/network/paper_cn.yaml as of
# commit bfb5ffe), on both tasks, 8 trials x 2000 episodes, fresh seed 3,
# 150,000 steps per trial at most (base: sensitivity.yaml):
#   python train.py -m +experiment=untuned threads=1
# Against the tuned network: features alpha ~ LogUniform(1e-3, 0.1) and
# epsilon ~ LogUniform(1e-3, 0.1), critic alpha 0.1, agent alpha 0.1 and
# epsilon 0.05, primitives alpha 1 and lambda 0.9, gamma 0.99 for all
# learners and for the shaping reward.
defaults:
  - sensitivity

name: untuned
env:
  kwargs:
    gamma: 0.99
network:
  nodes:
    features:
      module:
        alpha: {_target_: coagents.hyper.LogUniform, low: 0.001, high: 0.1}
        epsilon: {_target_: coagents.hyper.LogUniform, low: 0.001, high: 0.1}
    critic:
      module: {alpha: 0.1, gamma: 0.99}
    agent:
      module: {alpha: 0.1, epsilon: 0.05}
    primitives:
      module: {alpha: 1.0, lam: 0.9}
