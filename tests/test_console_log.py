"""train.log holds what the run printed, one redraw per progress-bar line (issue 14.6)."""

from __future__ import annotations

import logging
import sys

from coagents.console_log import tee


def test_tee_copies_stdout_stderr_and_logging_and_keeps_the_console(tmp_path, capsys):
    path = tmp_path / "train.log"
    with tee(path, header="python train.py x=1"):
        print("[train] hello")
        print("bad", file=sys.stderr)
        sys.stderr.write("\r 10%|#   |\r 50%|##  |\r100%|####|")
        sys.stderr.write("\n")
        logging.getLogger("some.library").warning("careful")
        sys.stdout.write("no newline at the end")
    lines = path.read_text().splitlines()
    assert lines[0].endswith("python train.py x=1") and lines[0].startswith("---- ")
    assert lines[1:] == ["[train] hello", "bad", "100%|####|", "careful", "no newline at the end"]
    captured = capsys.readouterr()
    assert "[train] hello" in captured.out and "50%" in captured.err  # the console got it all
    with tee(path, header="resumed"):
        print("second segment")
    assert path.read_text().splitlines()[-1] == "second segment"  # appended
