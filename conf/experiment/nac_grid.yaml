# @package _global_
# The paper's NAC parameter search (Section 8), as a Hydra sweep:
#   python train.py -m +experiment=nac_grid hydra/launcher=local
#   python train.py -m +experiment=nac_grid hydra/launcher=slurm hydra.launcher.partition=cpu
# identity basis; beta x alpha x lambda x gamma x epsilon = 4 x 5 x 3 x 2 x 5 = 600
# jobs, each 20 trials x 2000 episodes (the paper's NAC curve, 20 trials);
# a trial finishing no episode in 10^6 steps fails (the paper's rule; 1/3 of
# its best NAC trials did). The environment (and its shaping discount) stays
# the same for every job. Each trial holds a 1071 x 1071 float32 system
# (4.6 MB); 20 trials ~ 0.1 GB plus the checkpoint.
# Rank the finished jobs: python -m coagents.baselines.sweep multirun/<date>/<time>-nac_grid
defaults:
  - override /baseline: nac
  - override /logger: quiet

name: nac_grid
trainer:
  trials: 20
  episodes: 2000
  failure_steps: 1000000
  checkpoint_every: 200
hydra:
  sweeper:
    params:
      baseline.beta: 0,0.5,0.9,0.99
      baseline.alpha: 0.001,0.01,0.1,0.5,1.0
      baseline.lam: 0,0.5,0.9
      baseline.gamma: 0.99,0.9
      baseline.update_every: 3000,6000,10000,20000,50000
