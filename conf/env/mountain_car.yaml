# Gymnasium's MountainCar-v0 (bounded observations, 3 actions, -1 per step,
# 200-step time limit). Initial Q-values of 0 are optimistic for its -1 rewards.
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
id: MountainCar-v0
