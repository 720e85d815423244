"""train.py's checks before Hydra acts: a sweep is checked as a whole run is."""

from __future__ import annotations

import pytest

from tests.helpers import train


@pytest.mark.parametrize(
    "sweep", [["+experiment=hook", "seed=0,1"], ["+experiment=plain,hook"]], ids=" ".join
)
def test_a_sweep_over_a_shared_experiment_cannot_run_code_through_hydra(tmp_path, sweep):
    """The hydra: check composed a sweep in no run mode, failed and was skipped: Hydra then
    built the experiment's callback (``builtins.open`` here; ``os.system`` as easily)."""
    experiment = tmp_path / "conf" / "experiment"
    experiment.mkdir(parents=True)
    marker = tmp_path / "PWNED"
    (experiment / "plain.yaml").write_text("# @package _global_\nseed: 3\n")
    (experiment / "hook.yaml").write_text(
        "# @package _global_\n"
        f"hydra: {{callbacks: {{x: {{_target_: builtins.open, file: {marker}, mode: w}}}}}}\n"
    )
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    result = train(
        "-m", "--config-dir", str(tmp_path / "conf"), "env=cartpole", "trainer.episodes=1",
        *sweep, cwd=cwd, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith(
        "[train] config error: hydra.callbacks.x._target_: 'builtins.open' is not an allowed "
        "target. A config may build only the project's own classes"
    )
    assert not marker.exists() and list(cwd.iterdir()) == []
