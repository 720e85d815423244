# The natural actor-critic with LSTD-Q(lambda) (Peters & Schaal 2008), the
# paper's second baseline (coagents/baselines/nac.py; docs/baselines.md):
#   python train.py baseline=nac
# Bernoulli-logistic actuators over the identity basis with a bias: 50 x 21
# compatible features + 21 state features, a 1071 x 1071 LSTD-Q system per
# trial. The policy is updated every update_every steps (the paper's epsilon;
# the angle test did not converge for the paper's authors).
_target_: coagents.baselines.NaturalActorCritic
basis: identity
order: 1
alpha: 0.1           # theta <- theta + alpha w
beta: 0.9            # fraction of z, A, b kept after each policy update
lam: 0.5
gamma: 0.99          # NAC's own discount (Peters & Schaal's); the room shapes with env.kwargs.gamma = 1.0
trace: gamma_lambda  # z <- gamma*lam*z + phi_hat (`lambda`: as Peters & Schaal print it)
update: every        # every | angle
update_every: 10000  # the paper's epsilon
angle_threshold: 5.0 # degrees (update=angle)
angle_check_every: 1000
ridge: 1.0e-6        # relative Tikhonov regularisation of the solve
flush_every: 64      # rank-one terms of A batched into one matrix product
stats_dtype: null    # z, A, b dtype (null: float32, the learner's)
obs_low: ${env.obs_low}
obs_high: ${env.obs_high}
