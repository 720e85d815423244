k: 0                      # APCA(k); 0: agent and coagents learn every step
episodes: 100             # episodes per trial
trials: 1                 # independent trials, batched in one process
episode_step_cap: null    # truncate episodes at this length, in place of the env id's own limit (null: the id's own, if any)
failure_steps: 1000000    # the paper's rule: an episode this long fails its trial
trial_step_cap: null      # stop a trial after this many steps in all
checkpoint_every: 50      # episodes of the slowest trial between checkpoints (0: end only)
stop_after_episodes: null # stop (with a checkpoint) after this many episodes, to resume later
resume: null              # a run directory to continue
eval_every: 0             # greedy evaluation every N episodes of the slowest trial (0: never)
eval_episodes: 10         # evaluation episodes per trial, each at most eval_step_cap steps
eval_step_cap: 10000
param_check_every: 1000   # steps between checks of every parameter for non-finite values
