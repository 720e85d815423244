# Gymnasium's Acrobot-v1 (bounded observations; 500-step time limit).
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
id: Acrobot-v1
