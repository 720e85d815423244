"""The network benchmark runs and reports the documented keys (figures are not asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_network_benchmark_prints_json_with_the_documented_keys():
    result = subprocess.run(
        [sys.executable, "-m", "coagents.bench", "--json", "--steps", "8", "--loop-steps", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    for key in (
        "steps_per_s_1",
        "trial_steps_per_s_32",
        "speedup_vs_unit_loop",
        "peak_rss_mib_32",
        "unit_loop_steps_per_s",
    ):
        assert figures[key] > 0, key
    # the vectorised network beats 1500 single-unit modules stepped one by one
    assert figures["speedup_vs_unit_loop"] > 1


def test_breakdown_accounts_for_the_whole_step():
    from coagents.bench import breakdown

    parts = breakdown(1, "cpu", steps=5)
    nodes = ["lidar", "features", "critic", "agent", "primitives", "action"]
    expected = [f"{n}.act" for n in nodes] + [
        f"{n}.learn" for n in ("features", "critic", "agent", "primitives")
    ]
    assert set(expected) <= set(parts)
    timed = sum(v for k, v in parts.items() if not k.startswith("ref:") and k != "total")
    # environment + nodes + bookkeeping are the loop's whole work, less its own overhead
    assert 0.5 * parts["total"] <= timed <= parts["total"] * 1.001
    assert parts["network bookkeeping"] >= 0
    assert parts["ref: one pass over the feature weights"] > 0
