# Gymnasium's MountainCarContinuous-v0 (bounded observations, a Box(-1, 1)
# force, -0.1 a^2 per step and +100 at the goal, 999-step time limit): the
# generic network with its Gaussian actor for Box actions.
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
  # the generic network's settings for this task (conf/env/tuned/generic_mountain_car_continuous.yaml,
  # docs/stock_tasks.md); skipped for a network without such a file
  - optional /env/tuned@_global_.network: ${network}_mountain_car_continuous
id: MountainCarContinuous-v0
# The goal's +100 is found only by exploring: an optimistic critic (v = 50
# everywhere at first; generic network: critic.init_value) makes every state
# the actor has not yet visited look better than the ones it has, so it keeps
# pushing towards new states until it reaches the flag. With v = 0 the actor
# learns to stand still (return 0; docs/stock_tasks.md).
optimistic_value: 50.0
