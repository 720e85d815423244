# The coagent network of the paper's Figure 1 (Section 8): 1000 Q(lambda)
# feature coagents F_i, an agent choosing among 10 motor primitives from the
# 1000 features, 10 motor-primitive coagents P_i of 50 state-independent
# Bernoulli actor-critic coagents B_ij each, one Critic on the features for all
# 500 of them, and the multiplexer; APCA(0).
#
# Where the paper is silent (see docs/paper_network.md for the reasoning):
# - inputs: the 20 LIDAR readings scaled to [0, 1] by their range [0, sqrt(200)],
#   plus a bias, for every F_i;
# - F_i: Watkins's Q(lambda), two actions (the feature's value), epsilon-greedy,
#   with learning parameters drawn per unit from the distributions below (small
#   step sizes over two decades and rare exploration: slow, rarely exploring
#   features did best in our tuning), and random initial weights, so that each
#   feature starts as a random hyperplane;
# - the agent: Watkins's Q(lambda) over the 1000 binary features plus a bias, with a
#   normalised step size (alpha / |x|^2), since how many features are on varies,
#   optimistic initial values and rare epsilon-greedy exploration (0.01);
#   network=paper_cn_actor_critic makes it a softmax actor on the Critic instead;
# - the Critic: TD(lambda) over the features plus a bias, normalised step size.
_target_: coagents.network.CoagentNetwork
output: action
apca:
  k: ${trainer.k}
  groups: [[agent], [features, primitives]]
nodes:
  lidar:
    module: {_target_: coagents.nodes.BasisNode, kind: identity}
    inputs: [obs]
  features:
    module:
      _target_: coagents.units.QLambda
      n_units: 1000
      n_actions: 2
      algorithm: watkins
      alpha: {_target_: coagents.hyper.LogUniform, low: 0.00001, high: 0.001}
      gamma: 0.97
      lam: {_target_: coagents.hyper.Uniform, low: 0.0, high: 0.95}
      epsilon: {_target_: coagents.hyper.LogUniform, low: 0.0001, high: 0.01}
      normalize_step: true
      init_std: 1.0
      tie_break: first
    inputs: [lidar]
  critic:
    module:
      _target_: coagents.units.TDCritic
      alpha: 0.03
      gamma: 0.97
      lam: 0.9
      normalize_step: true
    inputs: [features]
  agent:
    module:
      _target_: coagents.units.QLambda
      n_units: 1
      n_actions: 10
      algorithm: watkins
      alpha: 0.3
      gamma: 0.97
      lam: 0.9
      epsilon: 0.01
      normalize_step: true
      init_value: 2.0
    inputs: [features]
  primitives:
    module:
      _target_: coagents.units.BernoulliActor
      n_units: [10, 50]
      state_independent: true
      alpha: 2.0
      gamma: 0.97
      lam: 0.0
    inputs: [features]
    critic: critic
  action:
    module: {_target_: coagents.nodes.Multiplexer, gate_credit: true}
    inputs: [agent, primitives]
