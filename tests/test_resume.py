"""Resume: the run's own config, nothing overwritten before it is read, only its own checkpoint.

Issue 15.2 (resuming into the same directory), 15.3 (checkpoint identity),
15.6 (one-line errors for damaged runs), 14.5 (extending a run, refused
overrides), 14.6 (a resume writes only into the resumed run).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

import train as train_script
from coagents import config as schema
from coagents.checkpoint import load_checkpoint, read_checkpoint, save_atomic
from coagents.config import register_configs
from coagents.errors import CheckpointError, ConfigError, RunDirError
from coagents.metrics import read_metrics
from coagents.resume import hydra_quote, resume_command, shell_quote
from coagents.run_dir import read_identity
from coagents.trainer import Trainer
from tests.helpers import ROOT, train

register_configs()
COMMON = ["env=cartpole", "logger.progress=false", "trainer.trials=2", "trainer.episodes=6"]


def rows(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(run)]


def snapshot(run: Path) -> dict:
    return {p.relative_to(run): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """``part``: stopped after 3 of 6 episodes; ``whole``: the same run uninterrupted."""
    root = tmp_path_factory.mktemp("runs")
    out = {name: root / name for name in ("part", "whole")}
    train(*COMMON, "seed=3", "trainer.stop_after_episodes=3", f"hydra.run.dir={out['part']}")
    train(*COMMON, "seed=3", f"hydra.run.dir={out['whole']}")
    return out


@pytest.fixture(scope="module")
def eval_run(tmp_path_factory) -> Path:
    """Stopped after 3 of 6 episodes, evaluated after every episode."""
    run = tmp_path_factory.mktemp("eval") / "run"
    evaluation = ["trainer.eval_every=1", "trainer.eval_episodes=1", "trainer.eval_step_cap=20"]
    train(*COMMON, *evaluation, "trainer.stop_after_episodes=3", f"hydra.run.dir={run}")
    return run


@pytest.fixture
def part(runs, tmp_path) -> Path:
    copy = tmp_path / "part"
    shutil.copytree(runs["part"], copy)
    return copy


def resume_in_process(run: Path, *overrides: str):
    """train.py's checks and build for ``trainer.resume=run`` (nothing trained)."""
    given = [f"trainer.resume={run}", *overrides]
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=given)
    experiment, write = train_script.prepare_run(cfg, run, given, None)
    if experiment is not None:
        experiment.env.close()
    return experiment, write


# -- end to end -------------------------------------------------------------------------------
def test_resume_into_its_own_directory_reads_before_writing_and_equals_a_whole_run(
    runs, part, tmp_path
):
    config_before = (part / ".hydra" / "config.yaml").read_bytes()
    identity = read_identity(part)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    train(f"trainer.resume={part}", f"hydra.run.dir={part}", cwd=cwd)
    assert rows(part) == rows(runs["whole"])  # exactly the uninterrupted run
    assert (part / ".hydra" / "config.yaml").read_bytes() == config_before
    assert read_identity(part) == identity
    assert read_checkpoint(part)["identity"] == identity
    assert list(cwd.iterdir()) == []  # a resume writes only into the resumed run
    log = (part / "train.log").read_text()
    assert log.count("---- ") == 2 and "resumed: python train.py trainer.resume=" in log
    assert not json.loads((part / "summary.json").read_text())["interrupted"]
    # resuming it again has nothing to do and writes nothing
    before = snapshot(part)
    result = train(f"trainer.resume={part}", cwd=cwd)
    assert "has finished its 6 episodes; nothing to resume" in result.stdout
    assert snapshot(part) == before


def test_a_foreign_checkpoint_is_refused_with_one_line_and_nothing_changes(runs, part):
    # the same state, as another run with the same shapes would have written it
    state = load_checkpoint(part)
    save_atomic(state, part / "checkpoint.pt", identity={**read_identity(part), "run_id": "x" * 32})
    before = snapshot(part)
    result = train(f"trainer.resume={part}", check=False)
    assert result.returncode == 2
    assert "checkpoint.pt belongs to another run" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert snapshot(part) == before


def test_a_damaged_checkpoint_gives_one_line(part):
    (part / "checkpoint.pt").write_bytes(b"\x00garbage" * 100)
    before = snapshot(part)
    result = train(f"trainer.resume={part}", check=False)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "checkpoint.pt is" in result.stderr
    assert snapshot(part) == before


def test_refused_resumes_create_nothing(part, tmp_path):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    for args, message in (
        (["hydra.run.dir=elsewhere"], "a resume writes only into the resumed run"),
        (["-m", "seed=0,1"], "resume one run per call"),
    ):
        result = train(f"trainer.resume={part}", *args, cwd=cwd, check=False)
        assert result.returncode == 2 and message in result.stderr, result.stderr
    result = train("trainer.resume=no/such/run", cwd=cwd, check=False)
    assert result.returncode == 2 and "no run directory at no/such/run" in result.stderr
    assert list(cwd.iterdir()) == []


@pytest.mark.skipif(
    not hasattr(Trainer, "request_stop"), reason="needs the trainer that reopens done trials (H3)"
)
def test_resume_extends_a_finished_run(runs, tmp_path):
    run = tmp_path / "whole"
    shutil.copytree(runs["whole"], run)
    train(f"trainer.resume={run}", "trainer.episodes=8")
    assert {(r["trial"], r["episode"]) for r in read_metrics(run)} == {
        (t, e) for t in range(2) for e in range(8)
    }
    assert OmegaConf.load(run / ".hydra" / "config.yaml").trainer.episodes == 8


#: runs train.py with train.log unwritable, as on a read-only disk (root ignores chmod)
READ_ONLY_LOG = """
import builtins, errno, os, runpy, sys
import coagents.console_log as console_log
def read_only(path, mode="r", *args, **kwargs):
    if any(c in mode for c in "wax+"):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
    return builtins.open(path, mode, *args, **kwargs)
console_log.open = read_only
sys.argv = ["train.py", *sys.argv[1:]]
runpy.run_path({train!r}, run_name="__main__")
"""


def test_a_resume_on_a_read_only_disk_is_one_line_and_exit_4(part, tmp_path):
    """Issue 3: train.log was opened outside the handling of write errors (traceback, exit 1)."""
    before = snapshot(part)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = READ_ONLY_LOG.format(train=str(ROOT / "train.py"))
    result = subprocess.run(
        [sys.executable, "-c", code, f"trainer.resume={part}"], cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert result.returncode == 4, result.stderr
    assert result.stderr.splitlines() == [
        f"[train] cannot write {part / 'train.log'}: Read-only file system (the run directory "
        "is read-only; copy the run somewhere writable; the last checkpoint is intact: then "
        f"python train.py trainer.resume={part})"
    ]
    assert snapshot(part) == before


# -- run directories whose names Hydra's grammar would read ---------------------------------------
def in_shell(command: str, cwd: Path) -> subprocess.CompletedProcess:
    """``command`` (``python train.py ...``, as printed) run by bash, train.py by its path."""
    assert command.startswith("python train.py "), command
    script = '"$PYTHON" "$TRAIN" ' + command.removeprefix("python train.py ")
    env = {**os.environ, "PYTHON": sys.executable, "TRAIN": str(ROOT / "train.py")}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return subprocess.run(
        ["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


@pytest.mark.parametrize(
    ("path", "quoted"),
    [
        ("outputs/2026-12-12/10-00-00-paper_cn-LidarRoom-v0", None),  # bare: no quotes needed
        ("multirun/d/t/0-env=cartpole,seed=0", "'multirun/d/t/0-env=cartpole,seed=0'"),
        ("runs/it's a=b,c", "'runs/it\\'s a=b,c'"),
        ("runs/x=\\", "'runs/x=\\\\'"),  # a backslash before the closing quote: doubled
        ("runs/a\\'b", "'runs/a\\\\\\'b'"),  # one before a quote: doubled, quote escaped
        ("runs/a\\b=c", "'runs/a\\b=c'"),  # elsewhere Hydra reads a backslash as itself
        ("runs/[1]", "'runs/[1]'"),
        ("123", "'123'"),  # quoted: bare, Hydra would read a number
        ("null", "'null'"),
    ],
)
def test_a_path_quoted_for_hydra_parses_back_to_the_path(path, quoted):
    assert hydra_quote(path) == (quoted or path)
    override = OverridesParser.create().parse_override(f"trainer.resume={hydra_quote(path)}")
    assert override.value() == path


@pytest.mark.parametrize(
    ("word", "quoted"),
    [
        ("trainer.resume=/a/b", "trainer.resume=/a/b"),
        ("trainer.resume='m/0-env=a,seed=0'", "\"trainer.resume='m/0-env=a,seed=0'\""),
        ("trainer.resume='a\\'b'", "'trainer.resume='\"'\"'a\\'\"'\"'b'\"'\"''"),
        ("trainer.resume=$HOME", "'trainer.resume=$HOME'"),
    ],
)
def test_a_word_quoted_for_the_shell_reaches_the_program_unchanged(word, quoted):
    assert shell_quote(word) == quoted
    echoed = subprocess.run(["bash", "-c", f"printf %s {quoted}"], capture_output=True, text=True)
    assert echoed.stdout == word


def test_a_typed_resume_path_is_quoted_for_hydra_whether_or_not_the_user_quoted_it(tmp_path):
    """Issue 1: ``trainer.resume="$d"`` of a sweep job reaches train.py holding ``=`` and ``,``."""
    run = tmp_path / "0-env=cartpole,seed=0"
    run.mkdir()
    expected = [f"trainer.resume='{run}'", "trainer.episodes=9", f"hydra.run.dir='{run}'"]
    for typed in (str(run), f"'{run}'"):  # as the shell hands it over; quoted for Hydra
        argv = [f"trainer.resume={typed}", "trainer.episodes=9"]
        assert train_script.resume_argv(argv) == expected
        argv = [f"trainer.resume={typed}", f"hydra.run.dir={typed}", "trainer.episodes=9"]
        assert train_script.resume_argv(argv) == expected


def test_a_run_whose_path_holds_quotes_spaces_equals_and_commas_resumes_as_printed(runs, tmp_path):
    run = tmp_path / 'it\'s a "job" \\ 0-env=cartpole,seed=3'
    shutil.copytree(runs["part"], run)
    # typed bare (an argument list, as the shell hands over trainer.resume="$run")
    result = train(f"trainer.resume={run}", "trainer.stop_after_episodes=4", cwd=tmp_path)
    (printed,) = [
        line.removeprefix("[train] resume: ")
        for line in result.stdout.splitlines()
        if line.startswith("[train] resume: ")
    ]
    assert printed == resume_command(run)
    # the printed command, pasted into a shell
    result = in_shell(printed, tmp_path)
    assert result.returncode == 0, result.stderr
    assert rows(run) == rows(runs["whole"])
    assert not json.loads((run / "summary.json").read_text())["interrupted"]
    assert [p.name for p in tmp_path.iterdir()] == [run.name]  # nothing made elsewhere


# -- the checks, in process -------------------------------------------------------------------
def resave(run: Path, change) -> None:
    """Rewrite the run's checkpoint after ``change(state)``, with the run's own identity."""
    state = load_checkpoint(run)
    change(state)
    save_atomic(state, run / "checkpoint.pt", identity=read_identity(run))


def grow(tensor_key: str):
    def change(state):
        value = state["learner"][tensor_key]
        state["learner"][tensor_key] = torch.cat([value, value], dim=-1)

    return change


def offset(value: int):
    def change(state):
        state["trainer"]["table_offset"] = value

    return change


def edit_config(key: str, value):
    def edit(run: Path):
        path = run / ".hydra" / "config.yaml"
        cfg = OmegaConf.load(path)
        OmegaConf.update(cfg, key, value)
        OmegaConf.save(cfg, path)

    return edit


DAMAGE = {
    "metrics offset beyond the table": (
        lambda run: resave(run, offset((run / "metrics.jsonl").stat().st_size + 604)),
        CheckpointError,
        "but the table has",
    ),
    "metrics.jsonl missing": (
        lambda run: (run / "metrics.jsonl").unlink(),
        RunDirError,
        "metrics.jsonl is missing",
    ),
    "config missing": (
        lambda run: (run / ".hydra" / "config.yaml").unlink(),
        RunDirError,
        "config.yaml is missing",
    ),
    "config not YAML": (
        lambda run: (run / ".hydra" / "config.yaml").write_text("a: [b\n"),
        RunDirError,
        "not a readable YAML config",
    ),
    "run.json missing": (
        lambda run: (run / "run.json").unlink(),
        RunDirError,
        "run.json is missing",
    ),
    "config edited": (
        edit_config("network.agent.alpha", 0.5),
        ConfigError,
        "differs from the config the run started with",
    ),
    "config with an interpolation": (
        edit_config("seed", "${oc.env:HOME}"),
        ConfigError,
        "seed holds an interpolation",
    ),
    "unknown key in config": (
        edit_config("trainer.episdoes", 5),
        ConfigError,
        "trainer.episdoes",
    ),
    "config edited to a partial network": (  # issue 7: it was built first (AttributeError)
        edit_config("network._partial_", True),
        ConfigError,
        "config.yaml differs from the config the run started with",
    ),
    "shape mismatch": (
        lambda run: resave(run, grow("nodes.agent.weight")),
        CheckpointError,
        "nodes.agent.weight is .* in the checkpoint but",
    ),
    "garbage checkpoint": (
        lambda run: (run / "checkpoint.pt").write_bytes(b"PK\x03\x04" + b"\x00" * 64),
        CheckpointError,
        "damaged or not a checkpoint",
    ),
}


@pytest.mark.parametrize("case", list(DAMAGE), ids=list(DAMAGE))
def test_a_damaged_run_is_refused_naming_the_file_and_keeps_every_file(part, case):
    damage, kind, message = DAMAGE[case]
    damage(part)
    before = snapshot(part)
    with pytest.raises(kind, match=message) as info:
        resume_in_process(part)
    assert "\n" not in str(info.value)
    assert snapshot(part) == before


def test_an_evaluation_table_shorter_than_the_checkpoint_is_refused_before_anything_is_cut(
    eval_run, tmp_path
):
    """Issue 4: the trainer cut metrics.jsonl back before its own check of the eval table."""
    run = tmp_path / "run"
    shutil.copytree(eval_run, run)
    table = run / "eval" / "metrics.jsonl"
    recorded = table.stat().st_size  # the run stopped at its checkpoint
    assert recorded == read_checkpoint(run)["state"]["trainer"]["eval"]["offset"] > 0
    table.write_bytes(table.read_bytes()[: recorded // 2])
    with open(run / "metrics.jsonl", "a") as handle:  # a row past the checkpoint (a kill -9)
        handle.write(json.dumps({"trial": 0, "episode": 3, "steps": 9}) + "\n")
    before = snapshot(run)
    result = train(f"trainer.resume={run}", check=False)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"[train] cannot run: the checkpoint records {recorded} bytes of {table}, but the table "
        f"has {recorded // 2}: the checkpoint is not this table's; it cannot be resumed"
    ]
    assert snapshot(run) == before  # metrics.jsonl and train.log too


def test_a_missing_evaluation_table_is_refused_naming_it(eval_run, tmp_path):
    """Issue 4: a resume started a new evaluation table, the earlier rounds' rows lost."""
    run = tmp_path / "run"
    shutil.copytree(eval_run, run)
    recorded = (run / "eval" / "metrics.jsonl").stat().st_size
    (run / "eval" / "metrics.jsonl").unlink()
    before = snapshot(run)
    with pytest.raises(RunDirError) as info:
        resume_in_process(run)
    assert str(info.value) == (
        f"{run / 'eval' / 'metrics.jsonl'} is missing: the run's evaluation table is gone, so "
        f"the run cannot be resumed exactly (its checkpoint records {recorded} bytes of "
        "evaluation rows)"
    )
    assert snapshot(run) == before
    resume_in_process(eval_run)  # the run as it was resumes


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("trainer.trials=3", "trainer.trials: a resume runs the saved config"),
        ("seed=1", "seed: a resume runs the saved config"),
        ("network=paper_cn", "network: a resume runs the saved config"),
        ("+trainer.foo=1", "trainer.foo: a resume runs the saved config"),
        ("trainer.episodes=5", "trainer.episodes=5 is below the 6 episodes of the run"),
    ],
)
def test_overrides_a_resume_would_ignore_are_refused(part, override, message):
    with pytest.raises(ConfigError, match=message):
        resume_in_process(part, override)


def test_the_run_s_own_command_with_a_resume_added_is_accepted(part):
    # (overrides that give the saved values change nothing: they were refused all the same,
    # so re-running the command that started a run with trainer.resume= added failed)
    experiment, _ = resume_in_process(part, *COMMON, "seed=3", "trainer.k=0")
    assert experiment.resume and experiment.cfg.seed == 3
    with pytest.raises(ConfigError, match="seed: a resume runs the saved config"):
        resume_in_process(part, *COMMON, "seed=4")


def test_extending_and_run_control_overrides_are_accepted_and_saved(part):
    experiment, write = resume_in_process(
        part, "trainer.episodes=9", "trainer.checkpoint_every=2", "trainer.stop_after_episodes=4"
    )
    assert experiment.cfg.trainer.episodes == 9 and experiment.cfg.trainer.stop_after_episodes == 4
    write()
    saved = OmegaConf.load(part / ".hydra" / "config.yaml")
    assert (saved.trainer.episodes, saved.trainer.checkpoint_every) == (9, 2)
    resume_in_process(part)  # the identity still holds after the rewrite


def test_a_run_saved_before_the_schema_gained_a_setting_resumes(tmp_path, monkeypatch):
    # (the hash was taken of the saved config merged onto today's schema: a setting added
    # since, env.ks_score, refused every run saved before it as "differs")
    from coagents import resume
    from coagents.experiment import check_saved_config
    from coagents.run_dir import read_identity, write_resumed_config

    run = tmp_path / "run"
    train(*COMMON, "threads=1", "trainer.stop_after_episodes=1", f"hydra.run.dir={run}")
    monkeypatch.setattr(resume, "Config", LaterConfig)
    cfg = resume.load_saved_config(run)
    assert cfg.env.added_later == "what the code did before"
    assert check_saved_config(run) == read_identity(run)
    cfg.trainer.episodes = 5  # (an extended resume rewrites the file: still the run's)
    write_resumed_config(run, cfg)
    assert "added_later" not in (run / ".hydra" / "config.yaml").read_text()
    assert check_saved_config(run) == read_identity(run)


@dataclasses.dataclass
class LaterEnv(schema.EnvConfig):
    """The env settings with one added after a run was saved."""

    added_later: str = "what the code did before"


@dataclasses.dataclass
class LaterConfig(schema.Config):
    env: LaterEnv = dataclasses.field(default_factory=LaterEnv)


@pytest.mark.parametrize("env_id", ["FrozenLake-v1", "Taxi-v4"])
def test_a_toy_text_task_resumes_exactly(tmp_path, env_id):
    # (these keep their position in `s`, not `state`: their checkpoints held no env state,
    # and the resume command a stop printed was refused)
    args = ["env=gym", f"env.id={env_id}", "logger.progress=false", "threads=1",
            "trainer.trials=2", "trainer.episodes=6", "trainer.episode_step_cap=40"]  # fmt: skip
    full, part = tmp_path / "full", tmp_path / "part"
    train(*args, f"hydra.run.dir={full}")
    train(*args, "trainer.stop_after_episodes=3", f"hydra.run.dir={part}")
    train(f"trainer.resume={part}")
    assert rows(part) == rows(full) and len(rows(full)) == 12


def _saved_run(tmp_path, **trainer):
    """A run directory whose saved config is the schema's defaults with ``trainer`` and an
    ``allow_targets`` that a resume must not take from the file."""
    from coagents.config import Config
    from coagents.run_dir import CONFIG_FILE

    saved = OmegaConf.structured(Config)
    saved.allow_targets = ["builtins.print"]
    for key, value in trainer.items():
        saved.trainer[key] = value
    run = tmp_path / "run"
    (run / CONFIG_FILE).parent.mkdir(parents=True)
    (run / CONFIG_FILE).write_text(OmegaConf.to_yaml(saved))
    composed = OmegaConf.structured(Config)
    composed.trainer.resume = str(run)
    return run, composed


def test_a_resume_takes_run_control_from_its_own_command_never_from_the_saved_file(tmp_path):
    """The run stopped by ``stop_after_episodes=3`` resumes without that stop (it would
    stop again at once), unless this call gives one; the saved file's ``allow_targets``
    are dropped (the allow-list comes from this call's command line only)."""
    from coagents.resume import resumed_config

    run, composed = _saved_run(tmp_path, stop_after_episodes=3, episodes=6)
    cfg, changed, extended = resumed_config(run, composed, [f"trainer.resume={run}"])
    assert cfg.trainer.stop_after_episodes is None and list(cfg.allow_targets) == []
    assert cfg.trainer.resume == str(run) and cfg.trainer.episodes == 6
    assert (changed, extended) == (False, False)
    composed.trainer.stop_after_episodes, composed.trainer.episodes = 4, 8
    composed.allow_targets = ["math.*"]
    given = [f"trainer.resume={run}", "trainer.stop_after_episodes=4", "trainer.episodes=8",
             "allow_targets=[math.*]"]  # fmt: skip
    cfg, changed, extended = resumed_config(run, composed, given)
    assert (cfg.trainer.stop_after_episodes, cfg.trainer.episodes) == (4, 8)
    assert list(cfg.allow_targets) == ["math.*"] and (changed, extended) == (True, True)
