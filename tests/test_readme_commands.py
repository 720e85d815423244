"""Every ``python train.py`` command the README shows runs as written (issue 14.1).

The commands are read from the README itself: its ``bash`` blocks (lines
joined at ``\\``, split at ``&&``, comments dropped) and its inline code spans
that start with ``python train.py``. Each runs in a temporary working
directory (so its outputs land there, exactly where they would for a user),
with ``train.py`` named by its full path. Only the budget is cut, by
appending overrides that Hydra applies last (``trainer.episodes=1``, two
trials, short episodes): they do not touch what the commands test (config
composition, run and sweep directory names, launchers, resume), and sweep
commands keep their real sweep directory (no ``hydra.sweep.dir``), which is
what hid the bug of issue 14.1. A resume command's example directory is
replaced by a run the test makes first with the README's own first command.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.helpers import ROOT, train

README = ROOT / "README.md"
BUDGET = ["trainer.episodes=1", "trainer.trials=2", "trainer.episode_step_cap=20"]


def readme_commands(text: str, program: str = "python train.py") -> list[str]:
    """The README's ``program`` commands, in order, each once."""
    found = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = re.split(r"\s#", line, maxsplit=1)[0]
            found.extend(part.strip() for part in line.split("&&"))
    found.extend(re.findall(r"`(" + re.escape(program) + r"[^`]*)`", text))
    return list(dict.fromkeys(c for c in found if c == program or c.startswith(program + " ")))


COMMANDS = readme_commands(README.read_text())


def test_the_readme_shows_train_commands_and_a_sweep():
    assert "python train.py" in COMMANDS
    assert any(" -m " in c for c in COMMANDS) and any("trainer.resume=" in c for c in COMMANDS)


def sweep_dirs(cwd: Path) -> list[Path]:
    """The sweep directories under ``cwd``: where Hydra wrote a ``multirun.yaml``.

    Found wherever the command's config puts them (``multirun/<date>/<time>-<name>``
    by default, ``runs/sensitivity/<name>`` for the sensitivity presets).
    """
    return sorted({p.parent for p in cwd.rglob("multirun.yaml")})


def run_as_written(command: str, cwd: Path, extra: list[str]) -> subprocess.CompletedProcess:
    words = shlex.split(command)
    assert words[:2] == ["python", "train.py"], command
    return train(*words[2:], *extra, cwd=cwd, check=False, timeout=900)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> Path:
    """The README's first command (the Quick start), stopped after one episode to resume it."""
    cwd = tmp_path_factory.mktemp("quick")
    result = run_as_written(COMMANDS[0], cwd, [*BUDGET, "trainer.episodes=2",
                                               "trainer.stop_after_episodes=1"])  # fmt: skip
    assert result.returncode == 0, result.stderr
    (run,) = (cwd / "outputs").glob("*/*")
    return run


@pytest.mark.parametrize("command", COMMANDS[1:])
def test_readme_command_runs_as_written(command, tmp_path, quick_run):
    if "trainer.resume=" in command:
        run = tmp_path / "outputs" / quick_run.parent.name / quick_run.name
        shutil.copytree(quick_run, run)
        example = re.search(r"trainer\.resume=(\S+)", command).group(1)
        command = command.replace(example, str(run.relative_to(tmp_path)))
        result = run_as_written(command, tmp_path, [])
        assert result.returncode == 0, result.stderr
        assert json.loads((run / "summary.json").read_text())["interrupted"] is False
        assert [p.name for p in (tmp_path / "outputs").glob("*/*")] == [run.name]
        return
    result = run_as_written(command, tmp_path, BUDGET)
    if "device=cuda" in command and not torch.cuda.is_available():
        assert result.returncode == 2 and "CUDA is not available" in result.stderr
        assert list(tmp_path.iterdir()) == []  # and nothing is left behind
        return
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    summaries = list(tmp_path.rglob("summary.json"))
    if " -m " in command:
        (sweep,) = sweep_dirs(tmp_path)
        if "+experiment=" not in command:  # no preset: Hydra's default sweep directory
            assert sweep.parent.parent == tmp_path / "multirun", sweep
        assert len(summaries) == len([p for p in sweep.iterdir() if p.is_dir()]) > 1
    else:
        assert len(summaries) == 1


def test_the_quick_start_command_runs_and_writes_a_named_run(quick_run):
    assert quick_run.parent.parent.name == "outputs"
    assert re.fullmatch(r"\d\d-\d\d-\d\d-paper_cn-LidarRoom-v0", quick_run.name)
    assert (quick_run / "train.log").read_text().count("[train]") >= 3


@pytest.mark.slow
def test_the_readme_sweep_runs_with_the_local_launcher(tmp_path):
    """The README names ``hydra/launcher=local`` for its plain sweep line (joblib processes).

    Slow (six jobs in two new processes); the default suite runs the joblib
    launcher into its real sweep directory in test_train.py.
    """
    (sweep_line,) = [c for c in COMMANDS if " -m " in c and "+experiment=" not in c]
    result = run_as_written(sweep_line, tmp_path, [*BUDGET, "hydra/launcher=local"])
    assert result.returncode == 0, result.stderr
    (sweep,) = (tmp_path / "multirun").glob("*/*")
    assert len(list(sweep.rglob("summary.json"))) == 6


def test_the_readme_plot_command_runs_on_a_run(tmp_path, quick_run):
    (plot,) = [c for c in readme_commands(README.read_text(), "python -m coagents.plot")]
    words = [sys.executable, *shlex.split(plot.replace("RUN_DIR", str(quick_run)))[1:]]
    result = subprocess.run(words, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
