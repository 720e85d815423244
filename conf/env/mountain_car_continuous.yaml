# Gymnasium's MountainCarContinuous-v0 (bounded observations, a Box(-1, 1)
# force, -0.1 a^2 per step and +100 at the goal, 999-step time limit): the
# generic network with its Gaussian actor for Box actions.
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
id: MountainCarContinuous-v0
