# The uniformly random policy (coagents/baselines/random_policy.py), the
# reference row of results tables:   python train.py env=cartpole baseline=random
# Every trial draws each action uniformly over the action space (Discrete,
# MultiBinary, MultiDiscrete or a bounded Box); it learns nothing. Evaluation
# episodes (trainer.eval_every) draw uniformly too, from their own generator.
_target_: coagents.baselines.RandomPolicy
