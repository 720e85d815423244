"""The benchmark runs and reports the documented keys (timings themselves are not asserted)."""

from __future__ import annotations

import json

import pytest

from envs import bench


def test_bench_json_keys(capsys):
    bench.main(["--json", "--min-time", "0.002"])
    results = json.loads(capsys.readouterr().out)
    assert set(results) == {
        "single_steps_per_s",
        "batched_1_world_steps_per_s",
        "batched_32_world_steps_per_s",
        "batched_1024_world_steps_per_s",
    }
    assert all(isinstance(v, float) and v > 0 for v in results.values())


def test_bench_table(capsys, monkeypatch):
    monkeypatch.setattr(bench, "BATCH_SIZES", (1, 2))  # the format, not the sizes, is tested here
    bench.main(["--min-time", "0.002"])
    out = capsys.readouterr().out
    assert "single env" in out and "N = 2 " in out and "world-steps/s" in out


@pytest.mark.parametrize("args", [["--min-time", "0"], ["--threads", "0"]])
def test_bench_rejects_bad_arguments(args):
    with pytest.raises(SystemExit):
        bench.main(args)
