# A SLURM cluster through submitit (pip install -e ".[cluster]"):
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=cpu seed=0,1,2
# Each job is one run of train.py (all its trials batched in one process).
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 2
tasks_per_node: 1
mem_gb: 8
nodes: 1
array_parallelism: 64
partition: null
