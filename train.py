"""Train a coagent network (or a baseline) with Hydra: ``python train.py [overrides]``.

    python train.py                                   # the paper's network on LidarRoom-v0
    python train.py env=lidar_room_modified trainer.trials=30 trainer.episodes=2000
    python train.py env=gym env.id=MountainCar-v0     # any registered Gymnasium id
    python train.py +experiment=paper_fig2            # a whole preset
    python train.py -m seed=0,1,2 trainer.k=0,1       # a sweep (see conf/hydra/launcher)
    python train.py trainer.resume=RUN_DIR            # continue (or extend) a run

Every output (config, TensorBoard events, metrics.jsonl, checkpoint.pt,
summary.json, train.log) goes to the run directory Hydra prints. Before
anything is written the config is checked (every error names its key), and
the learner is built only from allowed targets (coagents.safe_instantiate).

Exit status: 0 done (or stopped by ``trainer.stop_after_episodes``); 1 a
sweep with failed jobs (listed at its end) or an unexpected error; 2 a config,
checkpoint or run-directory error (nothing written); 3 diverged; 4 a file
could not be written (full or read-only disk); 130 / 143 stopped by SIGINT /
SIGTERM (with a checkpoint; the resume command is printed). In a sweep, a job
that fails writes ``error.txt`` in its directory and the sweep goes on.
"""

from __future__ import annotations

import errno
import re
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from coagents.config import register_configs, split_env_id, validate
from coagents.console_log import tee
from coagents.errors import CheckpointError, ConfigError, RunDirError
from coagents.experiment import endless_episodes_warning, prepare
from coagents.hydra_callbacks import REFUSED_FILE, created_below
from coagents.hydra_check import check_hydra_node, check_overrides_as_typed
from coagents.resume import (
    hydra_quote,
    resume_command,
    resumed_config,
    shell_quote,
    typed_path,
)
from coagents.run_dir import (
    ERROR_FILE,
    RESOLVED_ERROR_FILE,
    holds_run,
    new_identity,
    remove_empty,
    write_resumed_config,
    write_run_files,
)
from coagents.safe_instantiate import AllowList
from coagents.stopping import Interrupted, StopOnSignal, exit_code
from coagents.trainer import DivergenceError

register_configs()
CHECK_ERRORS = (ConfigError, CheckpointError, RunDirError)
EXIT_CHECK, EXIT_DIVERGED, EXIT_WRITE = 2, 3, 4


def one_line(error: BaseException) -> str:
    return " ".join(str(error).split())


def fail_early(message: str) -> None:
    print(f"[train] config error: {message}", file=sys.stderr)
    sys.exit(EXIT_CHECK)


# -- before Hydra: a resume writes only into the resumed run ---------------------------------
def resume_argv(argv: list[str]) -> list[str]:
    """Point Hydra's run directory at the resumed run (nothing else is created or written).

    The ``trainer.resume=`` argument is rewritten with its path quoted for
    Hydra (:func:`~coagents.resume.hydra_quote`), so a path holding ``=`` or
    ``,`` (every sweep job's directory) works typed bare, as the shell hands
    it over, as well as quoted for Hydra (:func:`~coagents.resume.typed_path`).

    Refuses, before Hydra creates anything: a resume in a sweep, a run
    directory that does not exist or whose path holds ``${``, and a
    ``hydra.run.dir`` other than the run.
    """
    pattern = re.compile(r"^(\+{0,2})trainer\.resume=(.*)$", re.DOTALL)
    given = [m for m in map(pattern.match, argv) if m]
    if not given:
        return argv
    value = typed_path(given[-1].group(2))
    if value in ("", "null", "None"):
        return argv
    if any(a in ("-m", "--multirun") for a in argv):
        fail_early(
            "trainer.resume: resume one run per call (a sweep would make a new sweep "
            "directory), e.g. for d in multirun/DATE/TIME-NAME/*/; do python train.py "
            'trainer.resume="$d"; done'
        )
    if "${" in value:
        fail_early(
            f"trainer.resume: {value} holds '${{', which Hydra reads as an interpolation even "
            "quoted; rename the run directory"
        )
    run = Path(value)
    if not run.is_dir():
        fail_early(f"trainer.resume: no run directory at {value}")
    rest = []
    for arg in argv:
        if re.match(r"^\+{0,2}hydra\.run\.dir=", arg):
            other = typed_path(arg.split("=", 1)[1])
            if Path(other).resolve() != run.resolve():
                fail_early(
                    f"hydra.run.dir={other}: a resume writes only into the resumed run "
                    f"({value}); drop hydra.run.dir"
                )
            continue
        match = pattern.match(arg)
        rest.append(f"{match.group(1)}trainer.resume={hydra_quote(value)}" if match else arg)
    return [*rest, f"hydra.run.dir={hydra_quote(value)}"]


# -- the allow-list of this call -------------------------------------------------------------
def typed_keys(overrides: list[str], swept: dict | None = None) -> list[str]:
    """The keys of ``overrides`` that the command line set.

    In a sweep, a job's overrides hold those of the config's
    ``hydra.sweeper.params`` too (the basic sweeper puts them first, then the
    command line's, one per key: a key typed on the command line replaces
    the config's). A config file may set ``hydra.sweeper.params``, so a
    job's override that carries one of those values is the config's, not typed.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    from_config: dict[str, set[str] | None] = {}
    for name, value in (swept or {}).items():
        try:
            param = parser.parse_override(f"{name}={value}")
            key = param.get_key_element()
            if param.is_discrete_sweep():
                values = set(param.sweep_string_iterator())
            else:
                values = {param.get_value_element_as_str()}
        except Exception:  # (Hydra refuses it itself; here: the key is the config's)
            key, values = str(name), None
        from_config[key] = values
    keys = []
    for override in parser.parse_overrides(list(overrides)):
        key = override.get_key_element()
        if key in from_config:
            values = from_config[key]
            if values is None or override.get_value_element_as_str() in values:
                continue
        keys.append(override.key_or_group)
    return keys


def command_line_allow(
    cfg: DictConfig, overrides: list[str], resume: bool, swept: dict | None = None
) -> AllowList:
    """Targets and env modules allowed beyond the project's own, from this command line only.

    ``allow_targets`` must come from the command line (a config file could
    otherwise allow itself anything); a ``_target_`` or a ``module:Id`` env
    id typed on the command line is allowed as typed; one that a config's
    ``hydra.sweeper.params`` (``swept``) put in a sweep job's overrides is not.
    """
    keys = typed_keys(overrides, swept)
    if "allow_targets" not in keys and list(cfg.allow_targets):
        raise ConfigError(
            "allow_targets is set in a config file; it is honoured only on the command line "
            "or in COAGENTS_ALLOW_TARGETS, so that a shared config cannot allow itself anything"
        )
    extra = list(cfg.allow_targets)
    if not resume:
        for key in keys:
            if key == "_target_" or key.endswith("._target_"):
                extra.append(str(OmegaConf.select(cfg, key)))
        if "env.id" in keys:
            module, _ = split_env_id(cfg.env.id)
            if module is not None:
                extra.append(module)
    return AllowList.from_sources(extra)


# -- the run -----------------------------------------------------------------------------------
def prepare_run(cfg: DictConfig, run_dir: Path, overrides: list[str], hc) -> tuple:
    """Check everything and build, writing nothing.

    Returns ``(experiment, write)``: ``write()`` writes the run's own files
    (called once training is about to start); ``(None, None)`` for a finished
    run resumed without more episodes.
    """
    resume = cfg.trainer.resume is not None
    swept = None
    if hc is not None and hc.mode == RunMode.MULTIRUN:  # (only a sweep applies the params)
        swept = OmegaConf.to_container(hc.sweeper, resolve=False).get("params")
    allow = command_line_allow(cfg, overrides, resume, swept)
    if resume:
        run_dir = Path(cfg.trainer.resume)
        cfg, changed, extended = resumed_config(run_dir, cfg, overrides)
        validate(cfg, allow)
        experiment = prepare(cfg, run_dir, resume=True, allow=allow)
        if not extended and "running" not in experiment.resumed_status:
            experiment.env.close()
            print(
                f"[train] {run_dir} has finished its {cfg.trainer.episodes} episodes; nothing "
                "to resume (extend it with trainer.episodes=N, N larger)"
            )
            return None, None

        def write() -> None:
            if changed:
                write_resumed_config(run_dir, cfg)
            set_aside_error(run_dir)

        return experiment, write
    holder = holds_run(run_dir)
    if holder is not None:
        raise RunDirError(
            f"hydra.run.dir: {run_dir} already holds a run ({holder}); resume it with "
            f"{resume_command(run_dir)}, or choose another directory"
        )
    validate(cfg, allow)
    identity = new_identity(cfg)
    experiment = prepare(cfg, run_dir, resume=False, allow=allow, identity=identity)

    def write() -> None:
        write_run_files(run_dir, cfg, identity, hydra_cfg=hc, overrides=overrides)

    return experiment, write


def set_aside_error(run_dir: Path) -> None:
    """Rename a sweep job's ``error.txt`` (the failure a resume recovers from, e.g. a
    full disk) to ``error.before_resume.txt``: kept, but no longer the run's status."""
    error = run_dir / ERROR_FILE
    if error.is_file():
        error.replace(run_dir / RESOLVED_ERROR_FILE)


def write_error_hint(error: OSError, run_dir: Path) -> str:
    where = error.filename or run_dir
    reason = error.strerror or str(error)
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        hint = "free some space"
    elif error.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        hint = "the run directory is read-only; copy the run somewhere writable"
    else:
        hint = "fix the file system"
    has_checkpoint = (run_dir / "checkpoint.pt").is_file()
    then = (
        f"; the last checkpoint is intact: then {resume_command(run_dir)}"
        if has_checkpoint
        else "; no checkpoint was written yet: start the run again"
    )
    return f"cannot write {where}: {reason} ({hint}{then})"


def report_summary(summary: dict, run_dir: Path, stopper: StopOnSignal) -> int:
    failed = summary["failed_trials"]
    timing = (
        f"{summary['global_step']} steps in {summary['wall_seconds']:.1f} s "
        f"({summary['trial_steps_per_second']:.0f} trial-steps/s)"
    )
    if summary.get("interrupted"):
        reason = summary.get("stopped_by") or stopper.reason or "trainer.stop_after_episodes"
        done = summary.get("episodes_done")
        print(
            f"[train] stopped ({reason}) after {min(done) if done else '?'} episodes per trial, "
            f"{timing}; checkpoint in {run_dir}"
        )
        print(f"[train] resume: {resume_command(run_dir)}")
        return exit_code(stopper.signum) if stopper.signum is not None else 0
    print(f"[train] done: {timing}; failed trials: {failed or 'none'}; outputs in {run_dir}")
    print(f"[train] plot it: python -m coagents.plot {shell_quote(str(run_dir))}")
    return 0


def train(run_dir: Path, experiment, header: str) -> tuple[int, str | None]:
    """Run a checked experiment, its console copied into ``train.log``.

    Returns the exit status and, for a failure, its one-line message.
    """
    started = False
    try:
        with tee(run_dir / "train.log", header=header), StopOnSignal() as stopper:
            started = True
            return _train_logged(run_dir, experiment, stopper)
    except OSError as error:  # train.log cannot be opened (a read-only disk) or closed
        if not started:
            experiment.env.close()
        message = write_error_hint(error, run_dir)
        print(f"[train] {message}", file=sys.stderr)
        return EXIT_WRITE, message


def _train_logged(run_dir: Path, experiment, stopper: StopOnSignal) -> tuple[int, str | None]:
    """The body of :func:`train`, its console already copied into ``train.log``."""
    cfg = experiment.cfg
    resume = experiment.resume
    print(
        f"[train] {cfg.name}: {cfg.trainer.trials} trial(s) x {cfg.trainer.episodes} "
        f"episodes of {cfg.env.id} on {cfg.device}, APCA k={cfg.trainer.k}, seed {cfg.seed}"
    )
    print(f"[train] {'resuming' if resume else 'writing'} {run_dir}")
    endless = endless_episodes_warning(cfg, experiment.env)
    for warning in [*experiment.warnings, *([endless] if endless else [])]:
        print(f"[train] warning: {warning}", file=sys.stderr)
    try:
        summary = experiment.run(on_trainer=stopper.attach)
    except Interrupted as signal_error:
        where = (
            f"the last checkpoint is in {run_dir}: {resume_command(run_dir)}"
            if (run_dir / "checkpoint.pt").is_file()
            else "no checkpoint was written yet"
        )
        message = f"stopped at once by {signal_error}; {where}"
        status = exit_code(signal_error.signum)
    except DivergenceError as error:
        message, status = f"diverged: {one_line(error)}", EXIT_DIVERGED
    except OSError as error:
        message, status = write_error_hint(error, run_dir), EXIT_WRITE
    except CHECK_ERRORS as error:  # raised by the trainer's own checks on load
        message, status = f"cannot resume: {one_line(error)}", EXIT_CHECK
    except Exception as error:
        traceback.print_exc()
        message, status = f"failed: {type(error).__name__}: {one_line(error)}", 1
    else:
        return report_summary(summary, run_dir, stopper), None
    print(f"[train] {message}", file=sys.stderr)
    return status, message


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    job_dir = Path(hc.runtime.output_dir)
    overrides = list(hc.overrides.task)
    resume = cfg.trainer.resume is not None
    run_dir = Path(cfg.trainer.resume) if resume else job_dir
    try:
        experiment, write = prepare_run(cfg, run_dir, overrides, hc)
    except CHECK_ERRORS as error:
        kind = "config error" if isinstance(error, ConfigError) else "cannot run"
        print(f"[train] {kind}: {one_line(error)}", file=sys.stderr)
        if multirun:
            # a directory that holds an earlier run (the sweep run again into it) keeps
            # that run's status: the refusal goes beside it, for this sweep's report only
            name = REFUSED_FILE if not resume and holds_run(job_dir) else ERROR_FILE
            (job_dir / name).write_text(f"{kind}: {one_line(error)}\n")
            return
        if not resume:
            remove_empty(job_dir, created_below(job_dir))
        sys.exit(EXIT_CHECK)
    except BaseException:
        if multirun and not isinstance(sys.exc_info()[1], KeyboardInterrupt | SystemExit):
            (job_dir / ERROR_FILE).write_text(f"error while building:\n{traceback.format_exc()}")
            print(f"[train] job failed:\n{traceback.format_exc()}", file=sys.stderr)
            return
        if not resume and not multirun:
            remove_empty(job_dir, created_below(job_dir))  # nothing was written: leave nothing
        raise
    if experiment is None:  # a finished run resumed without more episodes
        return
    try:
        write()
    except OSError as error:
        experiment.env.close()
        print(f"[train] {write_error_hint(error, run_dir)}", file=sys.stderr)
        sys.exit(EXIT_WRITE)
    header = "python train.py " + " ".join(shell_quote(o) for o in overrides)
    status, message = train(run_dir, experiment, ("resumed: " if resume else "") + header)
    if multirun and message is not None and status in (EXIT_DIVERGED, EXIT_WRITE, 1):
        (job_dir / ERROR_FILE).write_text(message + "\n")  # the sweep goes on
        return
    if status != 0:
        sys.exit(status)


def argv_allow(argv: list[str]) -> AllowList:
    """The allow-list of ``allow_targets=[...]`` on the command line and the environment."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    values: list[str] = []
    for arg in argv:
        if re.match(r"^\+{0,2}allow_targets=", arg):
            try:
                value = OverridesParser.create().parse_override(arg).value()
            except Exception:
                continue  # Hydra reports the malformed override itself
            values = [str(v) for v in value] if isinstance(value, list) else [str(value)]
    return AllowList.from_sources(values)


def argv_typed_keys(argv: list[str]) -> list[str]:
    """The keys ``argv``'s overrides set, a dict value's as each of its leaves' keys
    (``hydra.launcher.additional_parameters={a: 1}`` -> ``...additional_parameters.a``)."""
    from hydra._internal.utils import get_args_parser
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        overrides = get_args_parser().parse_args(argv).overrides
    except SystemExit:
        return []
    parser, keys = OverridesParser.create(), []

    def add(key: str, value) -> None:
        keys.append(key)
        if isinstance(value, dict):
            for child_key, child in value.items():
                add(f"{key}.{child_key}", child)

    for text in overrides:
        try:
            override = parser.parse_override(text)
            value = None if override.is_sweep_override() else override.value()
        except Exception:
            continue  # Hydra reports the malformed override itself
        add(override.key_or_group, value)
    return keys


def compose_or_refuse(argv: list[str]) -> list[DictConfig]:
    """The configs ``hydra.main`` will compose for ``argv`` (with ``-m``, each job's too).

    A config error exits 2 here: Hydra reports a misspelt key (``trainer.episdoes=5``), a wrong type
    (``trainer.episodes=abc``) or an unknown group option (``env=nope``)
    with exit 1, which docs/runs.md keeps for bugs, and in a sweep only after
    it has written the sweep's ``multirun.yaml``. So the config is composed
    first, as ``hydra.main`` will (nothing is built or run), and with ``-m``
    so is every job of the basic sweeper (as Hydra itself checks them, after
    creating the sweep directory). Each job's ``hydra:`` node is checked too
    (an ``+experiment=a,b`` sweep may set it). Nothing when ``argv`` runs
    nothing (``--help``, ``--cfg``, ...) or its flags do not parse: Hydra
    answers those.
    """
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_automatic_config_search_path, get_args_parser
    from hydra.core.config_search_path import SearchPathQuery
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        args = get_args_parser().parse_args(argv)
    except SystemExit:
        return []
    if args.help or args.hydra_help or args.cfg or args.info or args.shell_completion:
        return []
    config_name = args.config_name or "config"
    search_path = create_automatic_config_search_path(__file__, None, args.config_path or "conf")
    if args.config_dir is not None:
        search_path.prepend(
            provider="command-line",
            path=f"file://{Path(args.config_dir).resolve()}",
            anchor=SearchPathQuery(provider="schema"),
        )
    try:
        hydra_app = Hydra.create_main_hydra2(task_name="train", config_search_path=search_path)
        overrides = list(args.overrides)
        mode = hydra_app.get_mode(config_name=config_name, overrides=overrides)
        if mode is None or (args.multirun and mode == RunMode.RUN):  # as hydra.main decides
            mode = RunMode.MULTIRUN if args.multirun else RunMode.RUN
            overrides.append(f"hydra.mode={mode.name}")
        cfg = hydra_app.compose_config(
            config_name, overrides, run_mode=mode, with_log_configuration=False
        )
        check_overrides_as_typed(cfg.hydra, overrides)
        jobs = compose_sweep_jobs(hydra_app, cfg) if mode == RunMode.MULTIRUN else []
    except (HydraException, OmegaConfBaseException) as error:
        message = str(error).split("\nConfig search path:")[0]  # Hydra's own paths: noise
        cause = error.__cause__
        if isinstance(cause, OmegaConfBaseException):  # its first line; then full_key etc.
            message += f" ({str(cause).splitlines()[0]})"
        fail_early(one_line(message))
    finally:
        GlobalHydra.instance().clear()
    return [cfg, *jobs]


BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
#: from this many jobs on, the check of a sweep's configs says that it is under way
MANY_JOBS = 200


def compose_sweep_jobs(hydra_app, cfg: DictConfig) -> list[DictConfig]:
    """Each job's config of the sweep, composed as the basic sweeper will (others: none)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    sweeper = cfg.hydra.sweeper
    if sweeper.get("_target_") != BASIC_SWEEPER:
        return []
    params = [f"{key}={value}" for key, value in (sweeper.get("params") or {}).items()]
    parser = OverridesParser.create(config_loader=hydra_app.config_loader)
    parsed = parser.parse_overrides([*params, *cfg.hydra.overrides.task])
    jobs = [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
    if len(jobs) >= MANY_JOBS:  # (0.13-0.15 s each here: 15 minutes for ks_grid)
        print(
            f"[train] checking the configs of the sweep's {len(jobs)} jobs before any starts",
            file=sys.stderr,
            flush=True,
        )
    composed = []
    for job in jobs:
        job_cfg = hydra_app.config_loader.load_sweep_config(cfg, list(job))
        # (Hydra composes a job from the sweep's hydra overrides and the job's)
        check_overrides_as_typed(job_cfg.hydra, [*cfg.hydra.overrides.hydra, *job])
        composed.append(job_cfg)
    return composed


if __name__ == "__main__":
    sys.argv[1:] = resume_argv(sys.argv[1:])
    try:
        allow, typed = argv_allow(sys.argv[1:]), argv_typed_keys(sys.argv[1:])
        for composed in compose_or_refuse(sys.argv[1:]):  # a job may set hydra: (+experiment=)
            check_hydra_node(composed.hydra, allow, typed)
    except ConfigError as error:
        fail_early(one_line(error))
    main()
