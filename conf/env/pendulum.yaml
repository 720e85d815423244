# Gymnasium's Pendulum-v1 (observations cos, sin, angular velocity, bounded by
# [-1, -1, -8] .. [1, 1, 8]; a Box(-2, 2) torque; 200-step time limit): the
# generic network with its Gaussian actor for Box actions.
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
  # the generic network's settings for this task (conf/env/tuned/generic_pendulum.yaml,
  # docs/stock_tasks.md); skipped for a network without such a file
  - optional /env/tuned@_global_.network: ${network}_pendulum
id: Pendulum-v1
