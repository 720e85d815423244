# Kohl & Stone's (2004) policy gradient ("K&S"), the paper's first baseline
# (coagents/baselines/ks.py; docs/baselines.md):   python train.py baseline=ks
# The 50 actuators are Bernoulli-logistic units over a fixed basis of the 20
# LIDAR readings (scaled to [0, 1] by the observation space's bounds), all
# weights starting at 0 (the uniformly random policy). Every iteration
# evaluates t perturbed policies for one episode each.
_target_: coagents.baselines.KohlStone
basis: fourier       # identity (with a bias) | fourier | polynomial (uncoupled); or "fourier:2"
order: 1             # n: d*n + 1 features for fourier / polynomial
t: 10                # perturbed policies per iteration
eta: 0.1             # L2 length of every step
epsilon: 0.1         # perturbation of every parameter
episodes_per_policy: 1
# the env's choice (env.ks_score): `return`, but minus the episode length on the
# LIDAR rooms, where the (misleading) shaping makes the undiscounted return grow
# with episode length (docs/baselines.md)
score: ${env.ks_score}
gamma: 0.99          # only for score=discounted_return
empty_zero_group: skip   # an empty +/0/- group zeroes that dimension (t <= 2 never steps)
resample_first_action: true
obs_low: ${env.obs_low}    # null: the observation space's bounds
obs_high: ${env.obs_high}
