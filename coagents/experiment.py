"""From a validated config to a finished run: the glue ``train.py`` calls.

:func:`prepare` builds the trials' environments and the learner (only from
allowed targets: :mod:`coagents.safe_instantiate`) and runs every check that
needs them, writing nothing; for a resume it also checks the checkpoint
against the run (identity, checksum, shapes, the metrics table). Then
:meth:`Experiment.run` hands both to the :class:`~coagents.trainer.Trainer`.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from hydra.errors import InstantiationException
from omegaconf import DictConfig, OmegaConf

from coagents.checkpoint import check_identity as check_checkpoint_identity
from coagents.checkpoint import read_checkpoint
from coagents.config import (
    check_env,
    learner_key,
    resolve_primitives_node,
    split_env_id,
    unbounded_hint,
)
from coagents.errors import CheckpointError, ConfigError, RunDirError
from coagents.metrics import METRICS_NAME, check_resume_offset
from coagents.network import UnusedNodeWarning, unused_nodes
from coagents.run_dir import read_identity, saved_config_hash
from coagents.safe_instantiate import AllowList, safe_instantiate
from coagents.spaces import ActionBoundsWarning
from coagents.trainer import EVAL_DIR, Trainer, TrainerSettings, copy_for_eval
from coagents.vector_env import make_vector_env


def build_learner(cfg: DictConfig, env, allow: AllowList | None = None) -> Any:
    """Instantiate the learner and set it up for ``env`` and ``cfg.trainer.trials``.

    The learner is ``cfg.baseline`` when one is selected (``baseline=ks``),
    else ``cfg.network``; either must offer ``setup(observation_space,
    action_space, batch_size=, seed=, device=)`` returning a set-up learner.
    Only allowed targets are built (``allow``: beyond the project's own).
    """
    key = learner_key(cfg)
    try:
        # (a config's network refuses a node with no path to its output, where one built in
        # Python warns: a whole run would go by with the slip; `unused: allow` keeps it)
        with unused_nodes("error"):
            learner = safe_instantiate(cfg[key], key, allow, _convert_="all")
    except InstantiationException as error:
        raise ConfigError(instantiation_message(error, key)) from None
    try:
        return learner.setup(
            env.single_observation_space,
            env.single_action_space,
            batch_size=cfg.trainer.trials,
            seed=cfg.seed,
            device=cfg.device,
        )
    except (TypeError, ValueError) as error:
        hint = unbounded_hint(cfg, env, error)
        message = f"{key}: {error}" + (f". {hint}" if hint else "")
        raise ConfigError(message) from None


def instantiation_message(error: InstantiationException, key: str) -> str:
    """One line for a failed build of ``cfg[key]``: a constructor's own refusal (a
    ``ValueError`` or ``TypeError``, e.g. a network's wiring error) as it says it in
    Python, after the key of the object that refused (Hydra's ``full_key``); any
    other failure as Hydra reports it."""
    cause = error.__cause__
    if not isinstance(cause, ValueError | TypeError):
        return f"{key}: {' '.join(str(error).split())}"
    lines = str(error).splitlines()
    inner = next((line[len("full_key: ") :] for line in lines if line.startswith("full_key: ")), "")
    where = f"{key}.{inner}" if inner else key
    return f"{where}: {' '.join(str(cause).split())}"


def build_env(cfg: DictConfig):
    """The trials' environments (``env.id``'s module, if any, was imported by validation)."""
    kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    try:
        return make_vector_env(
            split_env_id(cfg.env.id)[1],
            cfg.trainer.trials,
            device=cfg.device,
            max_episode_steps=cfg.trainer.episode_step_cap,
            render=cfg.env.render,
            kwargs=kwargs,
        )
    except (TypeError, ValueError) as error:
        hint = ""
        if kwargs and "Lidar" not in str(cfg.env.id):
            hint = " (another env's kwargs? env=gym env.id=... starts from none)"
        raise ConfigError(f"env (id={cfg.env.id!r}, kwargs={kwargs}): {error}{hint}") from None
    except (gym.error.DependencyNotInstalled, ImportError) as error:
        # (an optional dependency of the env, e.g. Box2D for LunarLander: Gymnasium's own
        # message says what to install; said before anything is written, not as a traceback)
        raise ConfigError(
            f"env.id={cfg.env.id!r}: the environment needs a package that is not installed: {error}"
        ) from None


def check_saved_config(run_dir: Path) -> dict[str, str]:
    """The run's identity, once its saved config is the one the run started with.

    Checked before anything is built from it: an edited config (say,
    ``_partial_: true`` under ``network:``) could otherwise fail to build with
    a traceback instead of being refused for what it is.
    """
    identity = read_identity(run_dir)
    if saved_config_hash(run_dir) != identity["config_hash"]:
        raise ConfigError(
            f"{run_dir / '.hydra' / 'config.yaml'} differs from the config the run started with "
            f"(its hash does not match {run_dir / 'run.json'}); a resume runs the run's own config"
        )
    return identity


def check_resume(
    cfg: DictConfig, run_dir: Path, learner, env, identity: dict[str, str]
) -> tuple[dict[str, str], list]:
    """Check that ``run_dir``'s checkpoint can resume this learner.

    Returns the run's identity (``identity``, from :func:`check_saved_config`)
    and the trials' statuses at the checkpoint.

    Refuses, each with one line naming the file (the run's identity and saved
    config checked already): a checkpoint that is empty, damaged, from
    another run or of other shapes than the learner, and a metrics table or
    evaluation table the checkpoint does not fit. All of it
    before anything is written: the trainer cuts the tables back only after.
    """
    payload = read_checkpoint(run_dir, "cpu")
    path = run_dir / "checkpoint.pt"
    check_checkpoint_identity(payload["identity"], identity, path)
    state = payload["state"]
    if not (isinstance(state, dict) and {"learner", "env", "trainer"} <= set(state)):
        raise CheckpointError(f"{path} is not a checkpoint of train.py (no learner/env/trainer)")
    _check_shapes(learner.state_dict(), state["learner"], path)
    if state["env"] is None:
        raise CheckpointError(
            f"{path} holds no environment state (the environment could not save one when it "
            "was written), so the run cannot resume exactly"
        )
    check_resume_offset(run_dir, int(state["trainer"]["table_offset"]))
    check_eval_offset(run_dir, state["trainer"])
    return identity, list(state["trainer"]["status"])


def check_eval_offset(run_dir: Path, trainer_state: dict) -> None:
    """Check that ``eval/metrics.jsonl`` holds the rows the checkpoint records.

    A missing table is refused when the checkpoint records rows of it (the
    trainer would start a new one, and the earlier rounds' rows would be
    gone), as a missing main table is; a shorter one, or one cut inside a
    row, is refused by :func:`~coagents.metrics.check_resume_offset`.
    """
    offset = int((trainer_state.get("eval") or {}).get("offset", 0))
    path = run_dir / EVAL_DIR / METRICS_NAME
    if not path.is_file():
        if offset:
            raise RunDirError(
                f"{path} is missing: the run's evaluation table is gone, so the run cannot be "
                f"resumed exactly (its checkpoint records {offset} bytes of evaluation rows)"
            )
        return
    check_resume_offset(path.parent, offset)


def _check_shapes(expected: dict, found: dict, path: Path) -> None:
    missing = [k for k in expected if k not in found]
    unexpected = [k for k in found if k not in expected]
    if missing or unexpected:
        raise CheckpointError(
            f"{path} does not fit the learner built from the run's config (missing: "
            f"{missing[:5]}, unexpected: {unexpected[:5]}); it was written by another network"
        )
    for key, value in expected.items():
        other = found[key]
        tensors = isinstance(value, torch.Tensor) and isinstance(other, torch.Tensor)
        if tensors and (value.shape != other.shape or value.dtype != other.dtype):
            raise CheckpointError(
                f"{path} does not fit the learner built from the run's config: {key} is "
                f"{list(other.shape)} {other.dtype} in the checkpoint but {list(value.shape)} "
                f"{value.dtype} in the learner"
            )


@dataclass
class Experiment:
    """Everything built for a run, checked, nothing written yet."""

    cfg: DictConfig
    run_dir: Path
    env: Any
    learner: Any
    resume: bool
    primitives_node: str | None
    identity: dict[str, str] | None = None
    #: for a resume: the trials' statuses at the checkpoint
    resumed_status: list = dataclasses.field(default_factory=list)
    #: the evaluation env (``trainer.eval_every``): made here, so that an env that
    #: cannot be copied is refused before anything is written
    eval_env: Any = None
    #: what the checks found worth saying but not refusing (``train.py`` prints each
    #: as a warning into train.log): the learner's Box actions leaving the space's bounds,
    #: a node with no path to the output where the config keeps it (``unused: warn``)
    warnings: list[str] = dataclasses.field(default_factory=list)

    def settings(self) -> TrainerSettings:
        """The trainer's settings, each read from ``trainer.<name>`` or ``logger.<name>``."""
        values = {}
        for item in dataclasses.fields(TrainerSettings):
            for group in ("trainer", "logger"):
                if item.name in self.cfg[group]:
                    values[item.name] = self.cfg[group][item.name]
        if "primitives_node" in values:
            values["primitives_node"] = self.primitives_node
        return TrainerSettings(**values)

    def run(self, on_trainer: Callable[[Trainer], None] | None = None) -> dict:
        """Train (``on_trainer`` gets the trainer first, e.g. for stop requests); the summary."""
        cfg = self.cfg
        kwargs = dict(seed=cfg.seed, tensorboard=cfg.logger.tensorboard)
        kwargs["flush_secs"] = cfg.logger.flush_secs
        kwargs["identity"] = self.identity
        kwargs["eval_env"] = self.eval_env
        with warnings.catch_warnings():  # (said at setup already: self.warnings)
            warnings.simplefilter("ignore", ActionBoundsWarning)
            trainer = Trainer(self.learner, self.env, self.run_dir, self.settings(), **kwargs)
        if on_trainer is not None:
            on_trainer(trainer)
        hparams = {
            "env": cfg.env.id,
            "learner": cfg.name,
            "seed": cfg.seed,
            "trials": cfg.trainer.trials,
            "episodes": cfg.trainer.episodes,
            "apca_k": cfg.trainer.k,
        }
        try:
            return trainer.run(
                resume=self.resume, config_text=OmegaConf.to_yaml(cfg), hparams=hparams
            )
        finally:
            self.env.close()
            if self.eval_env is not None:
                self.eval_env.close()


def prepare(
    cfg: DictConfig,
    run_dir: str | Path,
    resume: bool = False,
    allow: AllowList | None = None,
    identity: dict[str, str] | None = None,
) -> Experiment:
    """Build the env and the learner from ``cfg`` (already validated) and check them.

    For a resume the run's identity is read from ``run_dir``, the saved
    config's hash checked against it before anything is built, and the
    checkpoint checked against both; otherwise ``identity`` (a new run's) is used.
    """
    run_dir = Path(run_dir)
    if resume:
        identity = check_saved_config(run_dir)  # before building anything from cfg
    torch.set_num_threads(cfg.threads)
    # Eligibility traces decay geometrically; as denormal floats they would make
    # every update tens of times slower on x86 CPUs.
    torch.set_flush_denormal(True)
    env = build_env(cfg)
    try:
        check_env(cfg, env)
        learner, notes = build_learner_noting_warnings(cfg, env, allow)
        primitives = resolve_primitives_node(cfg, learner)
        status = []
        if resume:
            identity, status = check_resume(cfg, run_dir, learner, env, identity)
        eval_env = None
        if cfg.trainer.eval_every:
            try:
                eval_env = copy_for_eval(env)
            except TypeError as error:
                raise ConfigError(str(error)) from None
    except BaseException:
        env.close()
        raise
    return Experiment(
        cfg,
        run_dir,
        env,
        learner,
        resume,
        primitives,
        identity,
        status,
        eval_env=eval_env,
        warnings=notes,
    )


def build_learner_noting_warnings(
    cfg: DictConfig, env, allow: AllowList | None = None
) -> tuple[Any, list[str]]:
    """:func:`build_learner`, and the warnings of its checks it raised (an
    :class:`~coagents.spaces.ActionBoundsWarning`; an
    :class:`~coagents.network.UnusedNodeWarning`, where the config asks for
    ``unused: warn``), as lines naming the learner's key (``network: network output
    'agent': ...``), which ``train.py`` prints into train.log; every other warning goes
    on as usual."""
    key = learner_key(cfg)
    noted = (ActionBoundsWarning, UnusedNodeWarning)
    with warnings.catch_warnings(record=True) as caught:
        for category in noted:
            warnings.simplefilter("always", category)
        learner = build_learner(cfg, env, allow)
    notes = []
    for item in caught:
        if issubclass(item.category, noted):
            notes.append(f"{key}: {item.message}")
        else:
            warnings.warn_explicit(item.message, item.category, item.filename, item.lineno)
    return learner, notes


def endless_episodes_warning(cfg: DictConfig, env) -> str | None:
    """Why a run could run forever, or ``None``: an env without a time limit, and none of
    ``trainer.failure_steps``, ``episode_step_cap`` and ``trial_step_cap`` set, so an
    episode that never terminates (a policy that never reaches the goal) never ends.

    Only for Gymnasium envs stepped as copies (``env.env.envs``), whose registered
    limit is known; a torch env keeps its own rules.
    """
    settings = cfg.trainer
    if any(
        settings[key] is not None for key in ("failure_steps", "episode_step_cap", "trial_step_cap")
    ):
        return None
    copies = getattr(env.env, "envs", None)
    if not copies:
        return None
    spec = copies[0].spec
    if spec is not None and spec.max_episode_steps is not None:
        return None
    return (
        f"{cfg.env.id} has no time limit, and trainer.failure_steps, trainer.episode_step_cap "
        "and trainer.trial_step_cap are all null: an episode that never terminates would "
        "run forever (set one of them)"
    )


def run_experiment(
    cfg: DictConfig,
    run_dir: str | Path,
    resume: bool = False,
    allow: AllowList | None = None,
    identity: dict[str, str] | None = None,
) -> dict:
    """:func:`prepare` then :meth:`Experiment.run`; returns the summary."""
    return prepare(cfg, run_dir, resume, allow, identity).run()
