# @package _global_
# The K&S search we ran for the README's comparison: the region of the paper's
# grid that a fixed budget of experience can rank (16 jobs x 3 trials, each
# trial stopped after 300,000 steps, episodes cut at 5,000 steps):
#   python train.py -m +experiment=ks_region hydra/launcher=local
#   python -m coagents.baselines.sweep multirun/<date>/<time>-ks_region --last 20
# Few policies per iteration (t) and order <= 1 bases, because with episodes of
# thousands of steps a trial sees only ~100 episodes: t = 1000 would not finish
# one iteration. The perturbation and step sizes span the paper's useful decades.
defaults:
  - override /baseline: ks
  - override /logger: quiet

name: ks_region
trainer:
  trials: 3
  episodes: 10000
  episode_step_cap: 5000
  trial_step_cap: 300000
  checkpoint_every: 1000
hydra:
  sweeper:
    params:
      baseline.t: 10,50
      baseline.eta: 0.1,1
      baseline.epsilon: 0.1,1
      baseline.basis: identity,fourier:1
