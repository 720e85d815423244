# @package _global_
# The paper's control: 1000 fixed random features, original task, 30 trials.
# It does not learn, so its episodes stay long; each trial stops after
# trial_step_cap steps (recorded in summary.json as status "step_cap").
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
  trial_step_cap: 300000
  checkpoint_every: 500
