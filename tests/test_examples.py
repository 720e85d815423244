"""The examples under examples/ run as documented and do what they say."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_cartpole_example_learns_without_hydra():
    result = subprocess.run(
        [sys.executable, "examples/cartpole_coagents.py", "--episodes", "20", "--trials", "2"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    lengths = [float(v) for v in re.findall(r"mean length\s+([\d.]+)", result.stdout)]
    assert len(lengths) == 10
    # seed 0: 108 steps over episodes 1-2, 500 (the cap) from episode 10 on; random: ~22
    assert lengths[-1] > 300 and lengths[-1] > 2 * lengths[0]
