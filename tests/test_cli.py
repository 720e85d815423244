"""Every ``python -m`` command ends quietly when its reader closes the pipe (coagents/cli.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from coagents.cli import BROKEN_PIPE_STATUS, run_command

ROOT = Path(__file__).resolve().parents[1]

#: every module with a command line (``python -m MODULE``)
COMMANDS = [
    "coagents.bench",
    "coagents.baselines.bench",
    "coagents.baselines.sweep",
    "coagents.comdp",
    "coagents.export",
    "coagents.plot",
    "coagents.report",
    "coagents.sensitivity",
    "coagents.stock_report",
    "envs.bench",
]


def command_modules() -> dict[str, str]:
    """Every module with a ``__main__`` block, or a package's ``__main__.py``: its entry code."""
    found = {}
    for package in ("coagents", "envs"):
        for path in (ROOT / package).rglob("*.py"):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            text = path.read_text()
            if path.name == "__main__.py":
                found[module.removesuffix(".__main__")] = text
            elif 'if __name__ == "__main__":' in text:
                found[module] = text.split('if __name__ == "__main__":', 1)[1]
    return found


def test_every_command_ends_through_run_command():
    """The class, not the example: each command's entry code hands its main to
    run_command (so each one ends as the comdp test below shows)."""
    found = command_modules()
    assert set(found) == set(COMMANDS)
    for module, entry in found.items():
        assert "run_command(main)" in entry, module


def run_into_a_closed_pipe(*args: str) -> subprocess.CompletedProcess:
    """``python -m ARGS`` with stdout a pipe whose reader has already gone."""
    read, write = os.pipe()
    os.close(read)  # (every write the command makes now fails: EPIPE)
    try:
        return subprocess.run(
            [sys.executable, "-m", *args],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
    finally:
        os.close(write)


def test_a_command_whose_reader_has_gone_ends_with_141_and_no_traceback():
    """``python -m coagents.comdp --example | head -0``: the reader is gone before the
    first line (argparse's ``--help`` is no test of this: it drops a failed write itself)."""
    result = run_into_a_closed_pipe("coagents.comdp", "--example")
    assert result.returncode == BROKEN_PIPE_STATUS, result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("returned", "status"), [(0, 0), (3, 3), (None, 0), ({"figures": 1}, 0), (True, 0)]
)
def test_run_command_exits_with_an_int_main_returns_else_0(returned, status):
    with pytest.raises(SystemExit) as exit_:
        run_command(lambda: returned)
    assert exit_.value.code == status


def test_run_command_lets_other_errors_through():
    def main():
        raise ValueError("a real failure")

    with pytest.raises(ValueError, match="a real failure"):
        run_command(main)
