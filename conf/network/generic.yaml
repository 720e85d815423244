# A coagent network for any env with a Box observation and a Discrete or
# MultiBinary action space (coagents/generic.py): a Fourier basis of the
# observation, Q(lambda) feature coagents on it, and a Q(lambda) agent over
# both (choosing actions, or motor primitives for MultiBinary actions).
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
critic: {alpha: 0.1, gamma: 0.99, lam: 0.9, normalize_step: true}
apca:
  k: ${trainer.k}
  groups: [[agent], [features]]
