# Gymnasium's Acrobot-v1 (bounded observations; 500-step time limit).
id: Acrobot-v1
