# Gymnasium's Acrobot-v1 (bounded observations; 500-step time limit).
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
  # the generic network's settings for this task (conf/env/tuned/generic_acrobot.yaml,
  # docs/stock_tasks.md); skipped for a network without such a file
  - optional /env/tuned@_global_.network: ${network}_acrobot
id: Acrobot-v1
