# The generic network's settings for MountainCar-v0 (conf/env/mountain_car.yaml
# selects this file; a command-line network.* value still wins). Tuned on seed
# 0 (docs/stock_tasks.md): Sarsa(lambda) on a coupled Fourier basis of order 7
# (64 terms) with greedy actions (epsilon 0): the initial Q-values of 0 are
# optimistic for the -1 per step, which is all the exploration the task needs.
# No feature coagents: their exploratory flips made 3 of 8 trials never learn
# (-154 +- 14 with them, -147 +- 6 without, seed 0). So with trainer.k > 0
# there is one APCA group only, which is an error: add features to use APCA.
n_features: 0
order: 7
agent:
  alpha: 0.3
  lam: 0.9
  epsilon: 0.0
