# Gymnasium's CartPole-v1 (500-step time limit). Its velocities are unbounded,
# so the bases scale observations by these bounds (values outside are clipped).
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
  # the generic network's settings for this task (conf/env/tuned/generic_cartpole.yaml,
  # docs/stock_tasks.md); skipped for a network without such a file
  - optional /env/tuned@_global_.network: ${network}_cartpole
id: CartPole-v1
obs_low: [-2.4, -3.0, -0.2095, -3.5]
obs_high: [2.4, 3.0, 0.2095, 3.5]
# +1 per step: optimistic initial Q-values make the agent try both actions early
optimistic_value: 20.0
