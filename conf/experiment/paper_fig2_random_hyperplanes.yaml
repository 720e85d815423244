# @package _global_
# The second control: 1000 fixed random hyperplane features of the state
# (conf/network/paper_cn_random_hyperplanes.yaml), original task, 30 trials x
# 2000 episodes. These features are informative and the network learns.
#   python train.py +experiment=paper_fig2_random_hyperplanes
defaults:
  - override /env: lidar_room
  - override /network: paper_cn_random_hyperplanes
  - override /logger: quiet

name: paper_fig2_random_hyperplanes
trainer:
  k: 0
  trials: 30
  episodes: 2000
  trial_step_cap: 300000
  checkpoint_every: 500
