# @package _global_
# The paper's control: 1000 random fixed features (fair coins, independent of
# the state; see conf/network/paper_cn_random_features.yaml), original task,
# 30 trials. It does not learn, so its episodes stay ~2,300 steps long; each
# trial stops after trial_step_cap steps (59-125 episodes; recorded in
# summary.json as status "step_cap").
#   python train.py +experiment=paper_fig2_random_features
defaults:
  - override /env: lidar_room
  - override /network: paper_cn_random_features
  - override /logger: quiet

name: paper_fig2_random_features
trainer:
  k: 0
  trials: 30
  episodes: 2000
  trial_step_cap: 200000
  checkpoint_every: 500
