# Gymnasium's MountainCar-v0 (bounded observations, 3 actions, -1 per step,
# 200-step time limit). Initial Q-values of 0 are optimistic for its -1 rewards.
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
  # the generic network's settings for this task (conf/env/tuned/generic_mountain_car.yaml,
  # docs/stock_tasks.md); skipped for a network without such a file
  - optional /env/tuned@_global_.network: ${network}_mountain_car
id: MountainCar-v0
