# The generic network's settings for MountainCarContinuous-v0
# (conf/env/mountain_car_continuous.yaml selects this file; a command-line
# network.* value still wins). Tuned on seed 0 (docs/stock_tasks.md): a fixed
# standard deviation (the "auto" 0.5, a quarter of the range). A learned one
# shrinks under the -0.1 a^2 action cost before the flag is first found, and
# the trials that never find it learn to stand still (11 of 16 trials reached
# the flag with it, 16 of 16 without). Exploration comes from the optimistic
# critic as well (env.optimistic_value: 50).
actor:
  learn_sigma: false
