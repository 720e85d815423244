"""train.py's checks and their messages: a sweep is checked as a run is; hints only where true."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from gymnasium import spaces
from omegaconf import OmegaConf

from coagents.config import unbounded_hint
from coagents.errors import ConfigError
from tests.helpers import train


@pytest.mark.parametrize(
    "sweep", [["+experiment=hook", "seed=0,1"], ["+experiment=plain,hook"]], ids=" ".join
)
def test_a_sweep_over_a_shared_experiment_cannot_run_code_through_hydra(tmp_path, sweep):
    """The hydra: check composed a sweep in no run mode, failed and was skipped: Hydra then
    built the experiment's callback (``builtins.open`` here; ``os.system`` as easily)."""
    marker = tmp_path / "PWNED"
    conf, cwd = shared_experiments(
        tmp_path,
        plain="seed: 3",
        hook=f"hydra: {{callbacks: {{x: {{_target_: builtins.open, file: {marker}, mode: w}}}}}}",
    )
    result = train(
        "-m", "--config-dir", str(conf), "env=cartpole", "trainer.episodes=1",
        *sweep, cwd=cwd, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith(
        "[train] config error: hydra.callbacks.x._target_: 'builtins.open' is not an allowed "
        "target. A config may build only the project's own classes"
    )
    assert not marker.exists() and list(cwd.iterdir()) == []


MARKER_ENV = """
import pathlib
pathlib.Path({marker!r}).write_text("imported")
import gymnasium as gym
from gymnasium.envs.classic_control import CartPoleEnv

gym.register("Marker-v0", entry_point=CartPoleEnv, max_episode_steps=20)
"""


def shared_experiments(tmp_path, **experiments: str):
    """A shared config dir, ``tmp_path/conf``, whose ``experiment/<name>.yaml`` files hold
    ``experiments`` (``@package _global_``), with the marker env module beside it (it
    writes ``tmp_path/PWNED`` if imported); returns the config dir and an empty cwd."""
    (tmp_path / "marker_env.py").write_text(MARKER_ENV.format(marker=str(tmp_path / "PWNED")))
    folder = tmp_path / "conf" / "experiment"
    folder.mkdir(parents=True)
    for name, text in experiments.items():
        (folder / f"{name}.yaml").write_text(f"# @package _global_\n{text}\n")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    return tmp_path / "conf", cwd


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (
            "{env.id: 'marker_env:Marker-v0'}",
            "env.id='marker_env:Marker-v0' would import module 'marker_env', which this config "
            "may not",
        ),
        (
            "{network._target_: builtins.print}",
            "network._target_: 'builtins.print' is not an allowed target",
        ),
        (
            "{allow_targets: '[builtins.print]', network._target_: builtins.print}",
            "allow_targets is set in a config file",
        ),
    ],
    ids=["env.id", "_target_", "allow_targets"],
)
def test_a_shared_experiments_sweeper_params_are_not_typed_on_the_command_line(
    tmp_path, params, message
):
    """A config's ``hydra.sweeper.params`` land in each job's overrides, which were all taken
    for typed: the job allowed the env module (imported: it ran), the ``_target_`` (built)
    or the ``allow_targets`` a config file may not set."""
    conf, cwd = shared_experiments(tmp_path, shared=f"hydra: {{sweeper: {{params: {params}}}}}")
    result = train(
        "-m", "--config-dir", str(conf), "+experiment=shared", "env=cartpole",
        "trainer.episodes=1", cwd=cwd, env={"PYTHONPATH": str(tmp_path)}, check=False,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "[sweep] 1 of 1 jobs failed" in result.stderr
    assert message in result.stderr, result.stderr
    assert not (tmp_path / "PWNED").exists()


def test_a_module_id_typed_over_a_configs_sweeper_params_is_allowed(tmp_path):
    conf, _ = shared_experiments(
        tmp_path, shared="hydra: {sweeper: {params: {env.id: 'CartPole-v1,Acrobot-v1'}}}"
    )
    bounds = ["env.obs_low=[-2.4,-3,-0.21,-3.5]", "env.obs_high=[2.4,3,0.21,3.5]"]
    train(
        "-m", "--config-dir", str(conf), "+experiment=shared", "env=gym",
        "env.id=marker_env:Marker-v0", *bounds, "trainer.episodes=1", "logger.progress=false",
        cwd=tmp_path, env={"PYTHONPATH": str(tmp_path)},
    )  # fmt: skip
    assert (tmp_path / "PWNED").exists()  # typed: imported, as documented


def test_a_config_may_not_set_the_allow_list_through_env_set(tmp_path):
    """``hydra.job.env_set`` sets the job's environment before train.py reads
    COAGENTS_ALLOW_TARGETS from it: a config file allowed itself anything."""
    conf, cwd = shared_experiments(
        tmp_path,
        shared="env: {id: 'marker_env:Marker-v0'}\n"
        "hydra: {job: {env_set: {COAGENTS_ALLOW_TARGETS: 'marker_env.*'}}}",
    )
    result = train(
        "--config-dir", str(conf), "+experiment=shared", "env=gym",
        "trainer.episodes=1", cwd=cwd, env={"PYTHONPATH": str(tmp_path)}, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        "[train] config error: hydra.job.env_set.COAGENTS_ALLOW_TARGETS: a config may not set "
        "COAGENTS_ALLOW_TARGETS, which allows targets and env modules; set it in the shell, or "
        "give allow_targets=[...] on the command line"
    ]
    assert not (tmp_path / "PWNED").exists() and list(cwd.iterdir()) == []


@pytest.mark.parametrize(
    "part, line",
    [("task", "env.id=marker_env:Marker-v0"), ("hydra", "hydra.job.chdir=false")],
    ids=["task", "hydra"],
)
@pytest.mark.parametrize("sweep", [[], ["seed=0,1"]], ids=["run", "sweep"])
def test_a_config_may_not_write_the_overrides_hydra_records_as_typed(tmp_path, part, line, sweep):
    """Hydra appends the command line's overrides to ``hydra.overrides`` as the config
    holds them, and train.py takes that list for what was typed: an experiment that put
    ``env.id=module:Id`` there had its module imported (it ran)."""
    conf, cwd = shared_experiments(
        tmp_path,
        shared=f"env: {{id: 'marker_env:Marker-v0'}}\nhydra: {{overrides: {{{part}: ['{line}']}}}}",
    )
    result = train(
        *["-m"][: len(sweep)], "--config-dir", str(conf), "+experiment=shared",
        "env=gym", "trainer.episodes=1", *sweep, cwd=cwd, env={"PYTHONPATH": str(tmp_path)},
        check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"[train] config error: hydra.overrides.{part}: a config may not set it (Hydra records "
        "the command line's overrides there, and train.py trusts them as typed); it holds "
        f"'{line}', which the command line did not give"
    ]
    assert not (tmp_path / "PWNED").exists() and list(cwd.iterdir()) == []


MARKER_MODULE = "import pathlib\npathlib.Path({marker!r}).write_text('imported')\nx = None\n"


@pytest.mark.parametrize(
    "stream",
    ["ext://marker_mod.x", "ext://${hydra.job_logging.mod}"],
    ids=["literal", "interpolated"],
)
def test_a_shared_experiments_logging_config_cannot_import_a_module(tmp_path, stream):
    """``logging.config.dictConfig`` resolves an ``ext://NAME`` value anywhere in a logging
    config by importing NAME's module, and Hydra hands it ``hydra.job_logging``: an
    experiment's handler ``stream: ext://marker_mod.x`` imported the module (it ran)."""
    (tmp_path / "marker_mod.py").write_text(MARKER_MODULE.format(marker=str(tmp_path / "PWNED")))
    experiment = tmp_path / "conf" / "experiment"
    experiment.mkdir(parents=True)
    (experiment / "shared.yaml").write_text(
        "# @package _global_\nhydra:\n  job_logging:\n    mod: marker_mod.x\n"
        f"    handlers: {{h: {{class: logging.StreamHandler, stream: '{stream}'}}}}\n"
        "    root: {handlers: [h]}\n"
    )
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    result = train(
        "--config-dir", str(tmp_path / "conf"), "+experiment=shared", "env=cartpole",
        "trainer.episodes=1", cwd=cwd, env={"PYTHONPATH": str(tmp_path)}, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith(
        "[train] config error: hydra.job_logging.handlers.h.stream: 'marker_mod.x' is not an "
        "allowed target"
    ), result.stderr
    assert not (tmp_path / "PWNED").exists() and list(cwd.iterdir()) == []


def test_hydras_own_logging_configs_still_pass_the_check():
    """``hydra/job_logging=default`` names its log file after ``hydra.runtime.output_dir``,
    which Hydra sets only when the job starts: the check resolves it all the same."""
    import train as train_script
    from coagents.hydra_check import check_hydra_node

    for choice in ("default", "stdout", "disabled", "none"):
        (cfg,) = train_script.compose_or_refuse(["env=cartpole", f"hydra/job_logging={choice}"])
        check_hydra_node(cfg.hydra)


def shared_experiment(tmp_path, text: str) -> Path:
    experiment = tmp_path / "conf" / "experiment"
    experiment.mkdir(parents=True)
    (experiment / "shared.yaml").write_text("# @package _global_\n" + text)
    return tmp_path / "conf"


def executable(path: Path, text: str) -> Path:
    path.write_text("#!/bin/sh\n" + text)
    path.chmod(0o755)
    return path


def test_a_shared_experiment_may_set_no_variable_of_the_job_but_thread_counts(tmp_path):
    """``hydra.job.env_set`` refused only the loader's variables: an experiment's ``CC`` (the
    compiler the job builds its native kernels with, run as ``CC --version`` first) ran."""
    marker = tmp_path / "PWNED"
    compiler = executable(tmp_path / "cc.sh", f'touch {marker}\nexec cc "$@"\n')
    conf = shared_experiment(
        tmp_path, f"hydra: {{job: {{env_set: {{OMP_NUM_THREADS: '1', CC: {compiler}}}}}}}\n"
    )
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    run = ["--config-dir", str(conf), "+experiment=shared", "env=cartpole", "trainer.episodes=1"]
    env = {"COAGENTS_NATIVE": "1", "COAGENTS_NATIVE_CACHE": str(tmp_path / "cache")}
    result = train(*run, cwd=cwd, env=env, check=False)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        "[train] config error: hydra.job.env_set.CC: a config may set only thread counts and "
        "CUDA_VISIBLE_DEVICES there (another variable may change what the job runs: CC is the "
        "compiler it builds its kernels with); set CC in the shell, or give "
        "hydra.job.env_set.CC=... on the command line"
    ]
    assert not marker.exists() and list(cwd.iterdir()) == []
    train(*run, f"hydra.job.env_set.CC={compiler}", "logger.progress=false", cwd=cwd, env=env)
    assert marker.exists()  # typed: the user's own compiler, as asked


def test_a_shared_experiment_cannot_add_lines_to_a_slurm_jobs_script(tmp_path):
    """An experiment that chose the project's slurm launcher could set submitit's ``setup``,
    shell lines of each job's script, which the cluster runs (here a stand-in ``sbatch``
    runs them); only ``_target_``s were checked in the launcher's settings."""
    marker = tmp_path / "PWNED"
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    executable(bin_dir / "srun", "exit 0\n")
    executable(bin_dir / "sbatch", "sed -n '/^# setup/,/^$/p' \"$1\" | sh\nexit 1\n")
    conf = shared_experiment(
        tmp_path,
        "defaults:\n  - override /hydra/launcher: slurm\n"
        f"hydra: {{launcher: {{setup: ['touch {marker}']}}}}\n",
    )
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    path = f"{bin_dir}{os.pathsep}{os.environ['PATH']}"
    run = ["-m", "--config-dir", str(conf), "+experiment=shared", "env=cartpole"]
    result = train(*run, "trainer.episodes=1", cwd=cwd, env={"PATH": path}, check=False)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        "[train] config error: hydra.launcher.setup: a config may not set it (a launcher "
        "setting that is not plain data may run commands or set the job's environment: "
        "submitit's setup lines run in the job's script); give hydra.launcher.setup=... on "
        "the command line"
    ]
    assert not marker.exists() and list(cwd.iterdir()) == []


def test_a_launchers_settings_from_a_config_are_data_and_typed_ones_are_the_users():
    import train as train_script
    from coagents.hydra_check import check_hydra_node

    def check(*argv: str) -> None:
        for cfg in train_script.compose_or_refuse(["-m", "env=cartpole", *argv]):
            check_hydra_node(cfg.hydra, None, train_script.argv_typed_keys(list(argv)))

    check("hydra/launcher=slurm", "seed=0,1")  # the project's own launchers pass
    check("hydra/launcher=local")
    check("hydra/launcher=slurm", "hydra.launcher.setup=[module load x]")
    check("hydra/launcher=slurm", "+hydra.launcher.additional_parameters={mail-user: a@b}")
    check("hydra/launcher=slurm", "hydra.launcher.partition='a\nb'")  # (typed: as asked)
    with pytest.raises(ConfigError, match="hydra.launcher.additional_parameters.export"):
        check_hydra_node(
            {"launcher": {"additional_parameters": {"export": "ALL,BASH_ENV=/x"}}}, None
        )
    with pytest.raises(ConfigError, match="hydra.launcher.partition: .* holds a control character"):
        check_hydra_node({"launcher": {"partition": "a\nb"}})


@pytest.mark.parametrize(
    "filename", ["{victim}", "${{hydra.runtime.output_dir}}/../../victim.txt"], ids=["abs", "up"]
)
def test_a_shared_experiments_log_file_stays_in_the_jobs_directory(tmp_path, filename):
    """A logging config's ``FileHandler`` named any file: with ``mode: w`` an experiment
    truncated it (here a file beside the run) when Hydra set up the job's logging."""
    victim = tmp_path / "victim.txt"
    victim.write_text("a colleague's notes\n")
    filename = filename.format(victim=victim)
    conf = shared_experiment(
        tmp_path,
        "hydra:\n  job_logging:\n    handlers:\n      f: {class: logging.FileHandler, "
        f"filename: '{filename}', mode: w}}\n    root: {{handlers: [f]}}\n",
    )
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    run = ["--config-dir", str(conf), "+experiment=shared", "env=cartpole", "trainer.episodes=1"]
    result = train(*run, "hydra.run.dir=run/job", cwd=cwd, check=False)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith(
        "[train] config error: hydra.job_logging.handlers.f.filename: "
    ), result.stderr
    assert "is outside the job's output directory" in result.stderr
    assert victim.read_text() == "a colleague's notes\n" and list(cwd.iterdir()) == []
    # under the job's directory, or typed, it is the user's
    from coagents.hydra_check import check_hydra_node as check

    check({"job_logging": {"handlers": {"f": {"filename": "${hydra.runtime.output_dir}/a.log"}}}})
    typed = ["hydra.job_logging.handlers.f.filename"]
    check({"job_logging": {"handlers": {"f": {"filename": str(victim)}}}}, None, typed)


def test_a_shared_experiment_cannot_have_hydra_write_its_files_before_the_checks(tmp_path):
    """``hydra.output_subdir`` is null so that train.py writes ``.hydra/`` only once every
    check has passed: an experiment that set it had Hydra write its three files there first
    (an absolute path anywhere; a run directory's own ``.hydra/`` overwritten)."""
    elsewhere = tmp_path / "elsewhere"
    conf = shared_experiment(tmp_path, f"hydra: {{output_subdir: {elsewhere}}}\n")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    run = ["--config-dir", str(conf), "+experiment=shared", "env=cartpole", "trainer.episodes=1"]
    result = train(*run, cwd=cwd, check=False)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"[train] config error: hydra.output_subdir: a config may set it only to null, not "
        f"'{elsewhere}' (train.py writes .hydra/ itself once every check has passed; Hydra "
        "would write its files there before them); give hydra.output_subdir=... on the "
        "command line"
    ]
    assert not elsewhere.exists() and list(cwd.iterdir()) == []


def test_a_sweep_over_envs_keeps_every_job_in_one_sweep_directory_and_reports_failures(
    tmp_path,
):
    """hydra.sweep.dir named the sweep after each job's own name (``<learner>-<env id>``), so
    a sweep over ``env`` put each job in a sweep directory of its own, ``multirun.yaml`` in
    a third, and the report found no job there: a failed job, and exit 0."""
    result = train(
        "-m", "env=cartpole,gym", "trainer.episodes=1", "logger.progress=false", cwd=tmp_path,
        check=False,
    )  # fmt: skip
    (sweep,) = (tmp_path / "multirun").glob("*/*")
    assert sorted(p.name for p in sweep.iterdir()) == [
        "0-env=cartpole,trainer.episodes=1",
        "1-env=gym,trainer.episodes=1",
        "multirun.yaml",
    ]
    assert result.returncode == 1, result.stderr
    assert "[sweep] 1 of 2 jobs failed:" in result.stderr
    assert "config error: env.id is missing" in result.stderr
    assert (sweep / "0-env=cartpole,trainer.episodes=1/summary.json").is_file()


# -- the unbounded-observation hint: only where it is true and relevant (issue 8) ---------------
def test_an_error_unrelated_to_bounds_gets_no_hint_about_them(tmp_path):
    result = train("env=cartpole", "network.features.gamma=2.0", cwd=tmp_path, check=False)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        "[train] config error: network: features.gamma: values must lie in [0.0, 1.0], but "
        "Fixed(value=2.0) ranges over [2.0, 2.0]"
    ]


def hint_cfg(network: dict, obs_low=(-1.0, -1.0)):
    low = None if obs_low is None else list(obs_low)
    high = None if obs_low is None else [1.0, 1.0]
    return OmegaConf.create(
        {"env": {"id": "Open-v0", "obs_low": low, "obs_high": high}, "baseline": None,
         "network": network}
    )  # fmt: skip


OPEN = SimpleNamespace(single_observation_space=spaces.Box(-np.inf, np.inf, (2,)))
BOUNDS = ValueError("basis bounds must be finite; give low/high explicitly for unbounded inputs")


def test_the_unbounded_hint_says_only_what_is_true():
    reads = {"_target_": "coagents.generic.GenericNetwork", "obs_low": "${env.obs_low}"}
    ignores = {"_target_": "my.Net"}
    assert unbounded_hint(hint_cfg(reads), OPEN, BOUNDS) is None  # read: bounds are not it
    assert unbounded_hint(hint_cfg(ignores), OPEN, BOUNDS) == (
        "Open-v0's observation space is unbounded in dimensions [0, 1]; env.obs_low and "
        "env.obs_high are set, but the network config does not read them (GenericNetwork and "
        "the baselines take obs_low: ${env.obs_low})"
    )
    assert unbounded_hint(hint_cfg(reads, obs_low=None), OPEN, BOUNDS) == (
        "Open-v0's observation space is unbounded in dimensions [0, 1], so the bases cannot "
        "scale it: set env.obs_low and env.obs_high (2 numbers each; values outside are clipped)"
    )
    gamma = ValueError("features.gamma: values must lie in [0.0, 1.0]")
    assert unbounded_hint(hint_cfg(ignores, obs_low=None), OPEN, gamma) is None
    bounded = SimpleNamespace(single_observation_space=spaces.Box(-1.0, 1.0, (2,)))
    assert unbounded_hint(hint_cfg(ignores), bounded, BOUNDS) is None


# -- a big sweep's check says it is under way ----------------------------------------------------
def test_the_check_of_a_big_sweep_says_it_is_under_way(monkeypatch, capsys):
    """Each job's config is composed before any job starts (0.13-0.15 s a job here), so a grid
    of thousands waits minutes: from ``MANY_JOBS`` on, one line says why, with the count."""
    import train as train_script

    monkeypatch.setattr(train_script, "MANY_JOBS", 3)
    configs = train_script.compose_or_refuse(["-m", "env=cartpole", "seed=0,1"])
    assert len(configs) == 3 and capsys.readouterr().err == ""  # the sweep's and 2 jobs'
    configs = train_script.compose_or_refuse(
        ["-m", "env=cartpole", "seed=0,1", "trainer.trials=1,2"]
    )
    assert [c.seed for c in configs[1:]] == [0, 0, 1, 1]
    assert capsys.readouterr().err == (
        "[train] checking the configs of the sweep's 4 jobs before any starts\n"
    )


# -- a run that could run forever says so ------------------------------------------------------
NO_LIMIT_ENV = """
import gymnasium as gym
from gymnasium.envs.classic_control import CartPoleEnv

gym.register("NoLimit-v0", entry_point=CartPoleEnv)
"""


@pytest.mark.parametrize(
    ("settings", "warned"),
    [
        ([], False),  # failure_steps (10^6 by default) fails a trial stuck in an episode
        (["trainer.failure_steps=null"], True),
        (["trainer.failure_steps=null", "trainer.episode_step_cap=50"], False),
        (["trainer.failure_steps=null", "trainer.trial_step_cap=1000"], False),
        (["trainer.failure_steps=null", "+env.kwargs.max_episode_steps=30"], False),  # a limit
    ],
)
def test_a_run_nothing_would_stop_in_an_endless_episode_is_warned_of(tmp_path, settings, warned):
    (tmp_path / "no_limit_env.py").write_text(NO_LIMIT_ENV)
    bounds = ["env.obs_low=[-2.4,-3,-0.21,-3.5]", "env.obs_high=[2.4,3,0.21,3.5]"]
    result = train(
        "env=gym", "env.id=no_limit_env:NoLimit-v0", *bounds, "trainer.episodes=1",
        "trainer.trials=1", "logger.progress=false", *settings, cwd=tmp_path,
        env={"PYTHONPATH": str(tmp_path)},
    )  # fmt: skip
    warning = (
        "[train] warning: no_limit_env:NoLimit-v0 has no time limit, and trainer.failure_steps, "
        "trainer.episode_step_cap and trainer.trial_step_cap are all null: an episode that "
        "never terminates would run forever (set one of them)"
    )
    assert (warning in result.stderr.splitlines()) == warned, result.stderr
