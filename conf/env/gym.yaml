# Any registered Gymnasium environment, with the generic network:
#   python train.py env=gym env.id=MountainCar-v0
#   python train.py env=gym env.id=my_pkg.envs:MyEnv-v0    # Gymnasium's module:Id form
# The module of module:Id is imported only when env.id is given on the command
# line or the module is allowed (allow_targets=[my_pkg.*], COAGENTS_ALLOW_TARGETS).
# Observation bounds come from the observation space; where it is unbounded,
# give env.obs_low=[...] env.obs_high=[...] (one number per dimension).
defaults:
  - /network@_global_.network: generic   # the network that fits this env (network=... overrides)
id: ???
