# The paper's modified task: an actuator acts only if both ring neighbours are off, at 1/2.
defaults:
  - /network@_global_.network: paper_cn   # the network that fits this env (network=... overrides)
id: LidarRoomModified-v0
kwargs:
  shaping_scale: 0.01
  gamma: 1.0            # see lidar_room.yaml
  noise: 0.1
render: true          # periodic frames of room 0 in TensorBoard (drawn only then)
ks_score: neg_steps      # K&S scores an episode by minus its length here (docs/baselines.md)
