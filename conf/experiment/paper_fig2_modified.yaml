# @package _global_
# The paper's Figure 2, modified task (CN'): 30 trials x 2000 episodes.
#   python train.py +experiment=paper_fig2_modified
defaults:
  - override /env: lidar_room_modified
  - override /network: paper_cn
  - override /logger: quiet

name: paper_fig2_modified
trainer:
  k: 0
  trials: 30
  episodes: 2000
  checkpoint_every: 500
