# The generic network's settings for Acrobot-v1 (conf/env/acrobot.yaml selects
# this file; a command-line network.* value still wins). Tuned on seed 0
# (docs/stock_tasks.md): the coupled Fourier basis of order 2 (3^6 = 729
# terms) instead of the uncoupled order-3 one (19 terms) that order 3 gives
# six inputs; the uncoupled basis cannot express the joint angle-velocity
# conditions of a swing, and half the trials never reached the goal.
order: 2
