# A second control: the network of paper_cn.yaml with its 1000 learning feature
# coagents replaced by 1000 fixed random hyperplane features that never learn:
# each is a fixed random threshold 1[w . x > 0] of the scaled LIDAR readings plus
# a bias, with w ~ N(0, 1) (the hyperplanes the feature coagents start from).
# Unlike the coin features of paper_cn_random_features.yaml they are informative
# random projections of the state. Everything else is paper_cn.yaml's; a test
# keeps them in step.
#
# Where the paper is silent (see docs/paper_network.md for the reasoning):
# - inputs: the 20 LIDAR readings scaled to [0, 1] by their range [0, sqrt(200)],
#   plus a bias, for every F_i;
# - F_i: Watkins's Q(lambda), two actions (the feature's value), epsilon-greedy,
#   with learning parameters drawn per unit from the distributions below, and
#   random initial weights, so that each feature starts as a random hyperplane;
# - the agent: Watkins's Q(lambda) over the 1000 binary features plus a bias, with a
#   normalised step size (alpha / |x|^2), since how many features are on varies,
#   optimistic initial values and rare epsilon-greedy exploration (0.01);
#   network=paper_cn_actor_critic makes it a softmax actor on the Critic instead;
# - the Critic: TD(lambda) over the features plus a bias, normalised step size.
_target_: coagents.network.CoagentNetwork
output: action
apca:
  k: ${trainer.k}
  groups: [[agent], [primitives]]
nodes:
  lidar:
    module: {_target_: coagents.nodes.BasisNode, kind: identity}
    inputs: [obs]
  features:
    module:
      _target_: coagents.nodes.RandomFeatures
      n_features: 1000
      kind: hyperplane
      std: 1.0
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
