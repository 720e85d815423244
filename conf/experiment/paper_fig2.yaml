# @package _global_
# The paper's Figure 2, original task: the coagent network, 30 trials x 2000
# episodes, APCA(0), all trials batched in one process.
#   python train.py +experiment=paper_fig2
defaults:
  - override /env: lidar_room
  - override /network: paper_cn
  - override /logger: quiet

name: paper_fig2
trainer:
  k: 0
  trials: 30
  episodes: 2000
  checkpoint_every: 500
