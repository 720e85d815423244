# @package _global_
# The generic coagent network on CartPole-v1: 4 trials x 200 episodes.
#   python train.py +experiment=cartpole
defaults:
  - override /env: cartpole
  - override /network: generic

name: cartpole
trainer:
  trials: 4
  episodes: 200
