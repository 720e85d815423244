"""``python -m coagents.comdp``: see :mod:`coagents.comdp.apca_demo`."""

import torch

from coagents.cli import run_command
from coagents.comdp.apca_demo import main

# Every tensor here is tiny; intra-op threads only add overhead (and stall under load).
torch.set_num_threads(1)
run_command(main)
