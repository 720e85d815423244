# For sweeps: no progress bar, fewer histograms and images.
tensorboard: true
progress: false
histogram_every: 200
image_every: 500
flush_secs: 10.0
primitives_node: auto
