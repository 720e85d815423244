# The paper's 10x10 LIDAR room (Section 8), batched in torch (envs/).
defaults:
  - /network@_global_.network: paper_cn   # the network that fits this env (network=... overrides)
id: LidarRoom-v0
kwargs:
  shaping_scale: 0.01   # c in Phi(p) = -c |p - (3, 6)|^2
  gamma: 1.0            # gamma of the shaping reward F = gamma Phi(s') - Phi(s): the task is
                        # episodic and undiscounted (see docs/paper_network.md)
  noise: 0.1            # velocities scaled by U[0.9, 1.1] per step
render: true          # periodic frames of room 0 in TensorBoard (drawn only then)
ks_score: neg_steps      # K&S scores an episode by minus its length here (docs/baselines.md)
