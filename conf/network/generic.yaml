# A coagent network for any env with a Box, Discrete or MultiBinary observation
# and a Discrete, MultiBinary or Box action space (coagents/generic.py): a
# Fourier basis of the observation (its one-hot code for a discrete one),
# Q(lambda) feature coagents on it, and over both an agent: a
# Q(lambda) agent choosing actions (Discrete) or motor primitives
# (MultiBinary), or a Gaussian actor on a TD critic (Box).
_target_: coagents.generic.GenericNetwork
basis: fourier
order: 3
coupled: auto   # coupled Fourier basis if it has <= 1024 terms, else uncoupled
obs_low: ${env.obs_low}
obs_high: ${env.obs_high}
n_features: 32
features:
  alpha: {_target_: coagents.hyper.LogUniform, low: 0.001, high: 0.1}
  gamma: 0.99
  lam: {_target_: coagents.hyper.Uniform, low: 0.0, high: 0.9}
  epsilon: {_target_: coagents.hyper.LogUniform, low: 0.001, high: 0.05}
  init_std: 1.0
  tie_break: first
  normalize_step: true
agent:
  algorithm: sarsa
  alpha: 0.03
  gamma: 0.99
  lam: 0.8
  epsilon: 0.01
  normalize_step: true
  init_value: ${env.optimistic_value}
n_primitives: 10
primitives: {alpha: 1.0, gamma: 0.99, lam: 0.9}
# init_value: v(s) at the start (through the bias weight), the env's optimistic
# guess of the return, as for the agent's Q-values (MountainCarContinuous: 50)
critic:
  alpha: 0.1
  gamma: 0.99
  lam: 0.9
  normalize_step: true
  init_value: ${env.optimistic_value}
# Box actions: the Gaussian actor (coagents/units/gaussian.py). sigma,
# sigma_min, sigma_max: auto = 1/4, 1/40, 1/2 of the action range. Chosen in a
# short Pendulum-v1 smoke run (not tuned): alpha 0.003 / alpha_sigma 0.001 went
# from -1300 to about -460 in 200 episodes; 10x larger steps diverged.
actor:
  alpha: 0.003
  alpha_sigma: 0.001
  gamma: 0.99
  lam: 0.9
  normalize_step: true
  sigma: auto
  sigma_min: auto
  sigma_max: auto
apca:
  k: ${trainer.k}
  groups: [[agent], [features]]
