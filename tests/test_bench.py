"""The network benchmark runs and reports its documented keys.

Speeds are benchmark figures that ``python -m coagents.bench`` prints, not
assertions on wall time (which a busy machine makes fail by chance): these
tests hold the report's structure and its relations that hold by
construction, never a timing.
"""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from coagents import native

ROOT = Path(__file__).resolve().parents[1]


def test_network_benchmark_prints_json_with_the_documented_keys():
    args = ["--json", "--steps", "4", "--repeats", "2", "--trials", "1", "3", "--loop-steps", "1"]
    result = subprocess.run(
        [sys.executable, "-m", "coagents.bench", *args, "--skip", "busy,train"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    for key in (
        "steps_per_s_1",
        "trial_steps_per_s_1",
        "trial_steps_per_s_3",
        "peak_rss_mib_1",
        "peak_rss_mib_3",
        "rss_mib_per_trial",
        "unit_loop_steps_per_s",
        "speedup_vs_unit_loop",
    ):
        assert isinstance(figures[key], float | int) and math.isfinite(figures[key]), key
    assert isinstance(figures["cpu"], str) and figures["cpu"]
    if native.library() is not None:  # the vector paths the build runs: the CPU's best
        flags = importlib.import_module("coagents.native.library")._cpu_fingerprint().split()
        best = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else None
        assert figures["vector_paths"] in ("avx512", "avx2", "plain")
        if best is not None:
            assert figures["vector_paths"] == best
    for b in (1, 3):
        size = figures[f"size_{b}"]
        assert size["trials"] == b and size["trial_steps_per_s"] > 0
        # the best repeat is at least the sustained rate over all repeats
        assert size["trial_steps_per_s"] >= size["sustained_trial_steps_per_s"]
        if native.library() is not None:  # the bound is the fused plan's
            assert size["kernels"] == "native"
            assert 0 < size["bound_fraction"] == figures[f"bound_fraction_{b}"]
            assert size["bound_fraction"] == pytest.approx(
                size["bound_us"] / size["us_per_step"], rel=0.02, abs=2e-3
            )


def test_the_benchmark_refuses_bad_arguments():
    from coagents.bench import main

    for args in (
        ["--trials", "0"],
        ["--threads", "0"],
        ["--skip", "nothing"],
        ["--steps", "0"],
        ["--processes", "0"],
    ):
        with pytest.raises(SystemExit):
            main(args)


def test_processes_report_the_median_process_and_every_rate(monkeypatch, capsys):
    """``--processes 3``: each size in three fresh processes, the median one reported
    whole (its own fields, not a mix), every process's rate listed. With ``--json``
    stdout holds the JSON alone and the figures' lines go to stderr."""
    from coagents import bench

    rates = iter([30.0, 10.0, 20.0])
    calls = []

    def fake_child(args, threads, env=None):
        calls.append(args)
        rate = next(rates)
        return {"trials": 2, "trial_steps_per_s": rate, "sustained_trial_steps_per_s": rate / 2,
                "us_per_step": 2e6 / rate, "bound_us": None, "bound_fraction": None,
                "peak_rss_mib": rate, "kernels": "eager", "threads": 1}  # fmt: skip

    monkeypatch.setattr(bench, "_child", fake_child)
    out = bench.main(["--json", "--trials", "2", "--skip", "loop,train,busy", "--processes", "3"])
    assert len(calls) == 3 and all("size" in c for c in calls)
    printed = capsys.readouterr()
    assert json.loads(printed.out) == out
    assert "2 trial(s)" in printed.err and "the median of 3 fresh processes: 10, 20, 30" in (
        printed.err
    )
    size = out["size_2"]
    assert size["trial_steps_per_s"] == 20.0 == out["trial_steps_per_s_2"]
    assert size["peak_rss_mib"] == 20.0  # the median run's own figures
    assert size["process_rates"] == [30.0, 10.0, 20.0]


def test_trainer_breakdown_times_every_part_of_the_step_and_puts_the_trainer_back():
    """The parts are nested in the step, so they and "the rest" add up to it; the run
    is the experiment's (its summary's rate); the timed methods are the classes' own
    again after it."""
    from coagents import episodes, trainer
    from coagents.bench import TRAINER_PARTS, trainer_breakdown

    before = {
        name: cls.__dict__[name]
        for cls in (trainer.Trainer, episodes.EpisodeStats)
        for name in ("_env_step", "_act_learn", "_end_episodes", "_step", "add", "add_signals")
        if name in cls.__dict__
    }
    parts = trainer_breakdown(2, steps=40)
    labels = [label for label, _, _ in TRAINER_PARTS]
    per_call, calls = "ref: one step's episode ends, us per call", "ref: steps with episode ends"
    rate = "ref: trial-steps/s of the run (its summary)"
    assert list(parts) == [*labels, "the rest of the step", "step total", rate, per_call, calls]
    # (the step cap of 40 censors both trials' episodes at the last step: at least one call;
    # a call's cost is the per-step figure times the steps over the calls, so no less)
    ends = "episode ends: rows, logging, restarts"
    assert parts[calls] >= 1 and parts[calls] == int(parts[calls])
    assert parts[per_call] >= parts[ends] * (1 - 1e-9)
    assert all(parts[label] > 0 for label in labels) and parts["the rest of the step"] >= 0
    assert sum(parts[k] for k in [*labels, "the rest of the step"]) == pytest.approx(
        parts["step total"]
    )
    assert parts[rate] > 0
    for name, method in before.items():
        owner = trainer.Trainer if name.startswith("_") else episodes.EpisodeStats
        assert owner.__dict__[name] is method, name


def test_breakdown_names_every_part_and_fused_op():
    from coagents.bench import breakdown

    parts = breakdown(1, "cpu", steps=5)
    assert {"environment step", "total", "ref: one trivial tensor op"} <= set(parts)
    assert all(math.isfinite(v) for v in parts.values())
    calls = parts["ref: ATen calls per step (nested included)"]
    assert calls >= 0 and calls * 10 == int(calls * 10)  # a count over 10 steps
    if native.library() is not None:
        for kind, names in (
            ("act", ["noise", "lidar", "features", "critic", "agent", "primitives", "action"]),
            ("learn", ["critic", "features", "agent", "primitives"]),
        ):
            assert {f"op {kind}: {n}" for n in names} <= set(parts)
        assert parts["ref: one pass over the weights and traces"] > 0
        assert parts["ref: the plan's validity check"] > 0
        assert "network act + learn: the C plan" in parts
