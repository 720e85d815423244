tensorboard: true
progress: true          # a progress bar over episodes (false for sweeps)
histogram_every: 50     # episodes per trial between parameter histograms (0: end only)
image_every: 100        # episodes per trial between primitive pictures / renders (0: end only)
flush_secs: 2.0         # shortest time between event-file flushes at episode ends
primitives_node: auto  # the node holding the motor primitives (auto: "primitives" if any; null: none)
