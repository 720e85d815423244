# Local parallel sweeps, one process per job:
#   python train.py -m hydra/launcher=local seed=0,1,2,3
defaults:
  - joblib

n_jobs: 2
