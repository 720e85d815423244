# The generic network's settings for Pendulum-v1 (conf/env/pendulum.yaml selects
# this file; a command-line network.* value still wins). Tuned on seed 0
# (docs/stock_tasks.md): the coupled Fourier basis of order 5 (216 terms)
# instead of 3 (64): -240 +- 20 instead of -466 +- 159 over 8 trials at
# 100,000 steps; with order 3 two trials in eight never learned to swing up.
order: 5
