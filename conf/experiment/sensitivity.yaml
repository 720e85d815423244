# @package _global_
# The base of the sensitivity sweeps (issue 16.2; docs/paper_network.md,
# "How sensitive the result is"): the paper network (conf/network/paper_cn.yaml,
# unchanged) at 8 trials x 2000 episodes on the fresh seed 3 (seed 0 tuned it;
# see "Fresh seeds"). Run alone it is the reference point (every multiplier 1)
# of every sweep, on both tasks:
#   python train.py -m +experiment=sensitivity threads=1
# Each conf/experiment/sensitivity_<parameter>.yaml sweeps one parameter from
# here, on both tasks, and python -m coagents.sensitivity reads the results.
#
# - trial_step_cap: a setting that does not learn would otherwise run for hours
#   (an episode can last 10^5 steps); 150,000 steps per trial is about twice
#   the most any trial of the tuned network took for its 2000 episodes on the
#   fresh seed (75,914 steps: the modified task's reference run here, 8
#   trials; 60,303 / 69,350 in the 30-trial runs of the original / modified
#   task, whose means are 51,900 / 60,200). A trial stopped by the cap (or by
#   the failure rule) does not meet the paper's targets.
# - the learners' discounts: the features', agent's and primitives' gamma
#   follow the critic's, so that sweeping network.nodes.critic.module.gamma
#   moves all four together (the tuning record's "all learners gamma"); in
#   paper_cn.yaml they are four literals of the same value, 0.97.
defaults:
  - override /env: lidar_room
  - override /network: paper_cn
  - override /logger: quiet

name: sensitivity
seed: 3
trainer:
  k: 0
  trials: 8
  episodes: 2000
  trial_step_cap: 150000
  checkpoint_every: 0
logger:
  tensorboard: false
network:
  nodes:
    features: {module: {gamma: "${network.nodes.critic.module.gamma}"}}
    agent: {module: {gamma: "${network.nodes.critic.module.gamma}"}}
    primitives: {module: {gamma: "${network.nodes.critic.module.gamma}"}}
hydra:
  sweep:
    dir: runs/sensitivity/${name}
  job:
    config:
      override_dirname:
        exclude_keys: [trainer.resume, logger.progress, experiment, threads]
  sweeper:
    params:
      env: lidar_room,lidar_room_modified
