"""Structured config schemas for ``train.py`` and the checks run before training.

Hydra composes ``conf/config.yaml`` on top of the :class:`Config` schema
registered here, so a misspelt key or a value of the wrong type fails at
composition with the key's full name. :func:`validate` then checks, before
anything is built, each error naming the full key:

- no key the schema does not know (``+trainer.episdoes=5`` adds one, which
  Hydra accepts: it is refused here, with the closest known key);
- every number finite (``gamma=nan`` and ``alpha=inf`` pass range checks);
- ranges of the run's settings, the seed, the device, the observation bounds;
- the env id (a registered Gymnasium id, or Gymnasium's ``module:Id``, whose
  module is imported only if allowed: :mod:`coagents.safe_instantiate`);
- every ``_target_`` allowed and importable (:mod:`coagents.safe_instantiate`).

The network's graph (node names, inputs, critics, cycles, nodes with no path
to the output) is checked where a network built in Python is too, when
:class:`~coagents.network.CoagentNetwork` is made from the config, so the same
mistake gets the same error either way; that is still before training.

:func:`check_env` and :func:`check_learner` check what needs the built env and
learner (observation bounds against the space, ``logger.primitives_node``),
still before training.

Only ``train.py``, this module and :mod:`coagents.resume` know Hydra exists;
the rest of the toolkit is plain Python.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from coagents.errors import ConfigError
from coagents.safe_instantiate import AllowList, check_targets, plain
from coagents.vector_env import check_env_id

__all__ = [
    "Config",
    "ConfigError",
    "check_env",
    "check_learner",
    "register_configs",
    "resolve_primitives_node",
    "split_env_id",
    "validate",
]


@dataclass
class EnvConfig:
    """``env/``: which Gymnasium id to run, and how."""

    #: a registered id, or Gymnasium's ``module:Id`` (imports ``module``, which registers Id)
    id: str = MISSING
    kwargs: dict[str, Any] = field(default_factory=dict)
    #: bounds for bases over unbounded observations (e.g. CartPole's velocities);
    #: null: the observation space's own bounds, which must then be finite
    obs_low: list[float] | None = None
    obs_high: list[float] | None = None
    #: create the env with render_mode="rgb_array" (for the periodic TensorBoard frame)
    render: bool = False
    #: initial Q-values for value-based agents of generic networks: an optimistic
    #: guess of the return drives early exploration (CartPole: +1 per step)
    optimistic_value: float = 0.0
    #: how K&S (baseline=ks) scores this task's episodes: "return", or "neg_steps"
    #: where the return misleads (the LIDAR rooms: docs/baselines.md)
    ks_score: str = "return"


@dataclass
class TrainerConfig:
    """``trainer/``: APCA, budget, trials, caps and checkpoints."""

    k: int = 0
    episodes: int = 100
    trials: int = 1
    episode_step_cap: int | None = None
    failure_steps: int | None = 1_000_000
    trial_step_cap: int | None = None
    #: episodes of the slowest trial between checkpoints (0: only at the end)
    checkpoint_every: int = 50
    stop_after_episodes: int | None = None
    resume: str | None = None
    #: evaluation: every eval_every episodes of the slowest trial (0: never), eval_episodes
    #: greedy episodes per trial, each cut at eval_step_cap steps (coagents.trainer)
    eval_every: int = 0
    eval_episodes: int = 10
    eval_step_cap: int = 10_000
    #: steps between checks of every parameter for non-finite values (0: at the end only)
    param_check_every: int = 1000


@dataclass
class LoggerConfig:
    """``logger/``: TensorBoard, progress bar and what to log how often."""

    tensorboard: bool = True
    progress: bool = True
    histogram_every: int = 50
    image_every: int = 100
    flush_secs: float = 2.0
    #: the node holding motor primitives (pictures, speeds): ``auto`` takes a node
    #: named ``primitives`` if the network has one; ``null``: none; a name must exist
    primitives_node: str | None = "auto"


@dataclass
class Config:
    """The whole schema. A setting added here later must default to the behaviour the
    code had without it: a run saved before it resumes with that default
    (:func:`coagents.run_dir.saved_config_hash`)."""

    env: EnvConfig = field(default_factory=EnvConfig)
    network: Any = MISSING
    #: a baseline learner (conf/baseline/); when set, it is trained instead of the network
    baseline: Any = None
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    device: str = "cpu"
    threads: int = 1
    name: str = "run"
    #: extra ``_target_``s and env modules a config may use (``my_pkg.MyUnit``,
    #: ``my_pkg.*``); honoured only from the command line (see coagents.safe_instantiate)
    allow_targets: list[str] = field(default_factory=list)


#: the largest seed: numpy's and Gymnasium's seeding take 32-bit seeds everywhere
MAX_SEED = 2**32 - 1


# -- the run's name ---------------------------------------------------------------------------
def split_env_id(env_id: str) -> tuple[str | None, str]:
    """``"my_pkg.envs:MyEnv-v0"`` -> ``("my_pkg.envs", "MyEnv-v0")``; no module: ``(None, id)``."""
    module, sep, name = str(env_id).rpartition(":")
    return (module, name) if sep else (None, str(env_id))


def env_name(env_id: str) -> str:
    """A directory-safe name for an env id: the id without its module, ``/`` as ``-``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", split_env_id(env_id)[1]).strip("-") or "env"


def _run_name(*, _root_: DictConfig) -> str:
    """``<learner>-<env id>``: the baseline's name when one is trained, else the network's.

    The learner's name is its config group choice; the env's is the id
    actually run (``env=acrobot env.id=MountainCar-v0`` is a MountainCar run).
    The choices come from the composed config's ``hydra`` node where it is
    still there (naming the sweep directory), else from the running job's
    :class:`HydraConfig`; outside Hydra the learner is called ``run``.
    """
    choices: Any = None
    if "hydra" in _root_:
        choices = OmegaConf.select(_root_, "hydra.runtime.choices")
    if choices is None:
        from hydra.core.hydra_config import HydraConfig

        if HydraConfig.initialized():
            choices = HydraConfig.get().runtime.choices
    learner = "run"
    if choices is not None:
        baseline, network = choices.get("baseline"), choices.get("network")
        learner = baseline if baseline not in (None, "null", "None") else (network or "run")
    env_id = OmegaConf.select(_root_, "env.id", default=None, throw_on_missing=False)
    return f"{learner}-{env_name(env_id)}" if env_id else str(learner)


def _sweep_name(name: str) -> str:
    """``${sweep_name:${name}}``: the sweep's name, ``name`` as the sweep's own config has it.

    Cached: Hydra copies the sweep config's resolver cache into each job's
    config, so every job resolves ``hydra.sweep.dir`` to the sweep's directory,
    also where a job's own ``name`` differs (a sweep over ``env``, ``env.id``,
    ``network`` or ``baseline``: each job would otherwise land in a sweep
    directory of its own, away from ``multirun.yaml``, and the sweep's report
    would find none of them).
    """
    return str(name)


def register_configs() -> None:
    """Register the schema and the ``run_name`` and ``sweep_name`` resolvers (idempotent)."""
    ConfigStore.instance().store(name="base_config", node=Config)
    if not OmegaConf.has_resolver("run_name"):
        OmegaConf.register_new_resolver("run_name", _run_name)
    if not OmegaConf.has_resolver("sweep_name"):
        OmegaConf.register_new_resolver("sweep_name", _sweep_name, use_cache=True)


# -- checks before anything is built ----------------------------------------------------------
def _at_least(cfg: DictConfig, key: str, low: int, optional: bool = False) -> None:
    value = OmegaConf.select(cfg, key)
    if value is None and optional:
        return
    if value is None or isinstance(value, bool) or value < low:
        extra = " or null" if optional else ""
        raise ConfigError(f"{key} must be an integer >= {low}{extra}, got {value!r}")


def check_schema_keys(cfg: DictConfig) -> None:
    """Refuse keys the schema does not know (``+trainer.episdoes=5``), naming the closest one."""

    def walk(node: DictConfig, schema: type, prefix: str) -> None:
        hints = typing.get_type_hints(schema)
        for key in node:
            full = f"{prefix}{key}"
            if full == "hydra":
                continue  # Hydra's own settings (composed with return_hydra_config): hydra_check
            if key not in hints:
                close = difflib.get_close_matches(str(key), list(hints), n=1)
                hint = f"; did you mean {prefix}{close[0]}?" if close else ""
                raise ConfigError(
                    f"{full}: no such setting (known: {', '.join(sorted(hints))}){hint} "
                    "(a '+' override adds a key the schema does not know; nothing would read it)"
                )
            child = node._get_node(key)
            if dataclasses.is_dataclass(hints[key]) and isinstance(child, DictConfig):
                walk(child, hints[key], f"{full}.")

    walk(cfg, Config, "")


def learner_key(cfg) -> str:
    """The config key of the run's learner: ``baseline`` when one is selected, else ``network``."""
    return "baseline" if cfg.get("baseline") is not None else "network"


#: keys whose numbers may be infinite: bounds, where ``-inf``/``inf`` leave a side open (an
#: actor's ``low``/``high``, e.g. GaussianActor's), but not a hyperparameter distribution's
OPEN_BOUND_KEYS = frozenset({"low", "high"})


def check_finite(node: Any, key: str, bound: bool = False) -> None:
    """Every number under ``node`` must be finite (``nan`` and ``inf`` pass range checks),
    but for ``-inf``/``inf`` under a key of :data:`OPEN_BOUND_KEYS` (``bound``) outside
    a :mod:`coagents.hyper` distribution (whose draws must be finite numbers)."""
    if isinstance(node, dict):
        drawn = str(node.get("_target_", "")).startswith("coagents.hyper.")
        for child_key, child in node.items():
            child_name = f"{key}.{child_key}" if key else str(child_key)
            check_finite(child, child_name, child_key in OPEN_BOUND_KEYS and not drawn)
    elif isinstance(node, list | tuple):
        for index, child in enumerate(node):
            check_finite(child, f"{key}[{index}]", bound)
    elif isinstance(node, float) and not math.isfinite(node):
        if bound and not math.isnan(node):
            return
        open_side = " (-inf or inf leave a bound open)" if bound else ""
        raise ConfigError(f"{key} must be a finite number{open_side}, got {node}")


def import_env_module(env_id: str, allow: AllowList) -> str:
    """Import the module of a ``module:Id`` env id if allowed; returns the bare id.

    Raises:
        ConfigError: naming ``env.id`` when the module is not allowed or fails to import.
    """
    module, bare = split_env_id(env_id)
    if module is None:
        return bare
    if not allow.allows_module(module):
        raise ConfigError(
            f"env.id={env_id!r} would import module {module!r}, which this config may not: "
            "a module is imported only when env.id is given on the command line or the module "
            f"is allowed (allow_targets=[{module}.*] on the command line, or "
            f"COAGENTS_ALLOW_TARGETS={module}.*)"
        )
    try:
        importlib.import_module(module)
    except Exception as error:  # ImportError, or the module's own failure
        message = " ".join(str(error).split())
        raise ConfigError(
            f"env.id={env_id!r}: cannot import module {module!r} ({type(error).__name__}: "
            f"{message})"
        ) from None
    return bare


def _env_id_hint(env_id: str) -> str:
    """What to do about an unknown env id: name the module that registers it, or register
    the class that a ``module:Class`` id names (an entry point, which ``env.id`` is not)."""
    module, bare = split_env_id(env_id)
    if module is None:
        import gymnasium as gym

        try:
            namespace, name, _ = gym.envs.registration.parse_env_id(bare)
        except gym.error.Error:
            return ""
        if any((s.namespace, s.name) == (namespace, name) for s in gym.registry.values()):
            return ""  # (another version of a known env: Gymnasium's message says which)
        return (
            "; an id that your own module registers (gymnasium.register) is given as "
            f"env.id=MODULE:{bare}, which imports MODULE first"
        )
    import inspect

    obj = getattr(importlib.import_module(module), bare, None)  # (imported by validation)
    if inspect.isclass(obj):
        return (
            f"; {module}.{bare} is a class: env.id takes an id that {module} registers, e.g. "
            f"gymnasium.register('{bare}-v0', entry_point='{module}:{bare}') in {module} and "
            f"env.id={module}:{bare}-v0"
        )
    return f"; {module} was imported but registers no id {bare!r}"


def validate(cfg: DictConfig, allow: AllowList | None = None) -> None:
    """Check a composed config before anything is built; raise :class:`ConfigError`.

    ``allow`` lists the targets and env modules allowed beyond the project's
    own (default: none; ``train.py`` passes those of the command line).
    """
    allow = allow or AllowList()
    check_schema_keys(cfg)
    if OmegaConf.is_missing(cfg.env, "id"):
        raise ConfigError(
            "env.id is missing: give a registered Gymnasium id, e.g. env=gym env.id=MountainCar-v0 "
            "(or module:Id to import the module that registers it)"
        )
    task = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]) if "hydra" in cfg else cfg
    container = plain(task, "config")
    check_finite(container, "")
    _at_least(cfg, "trainer.k", 0)
    if cfg.trainer.k and cfg.get("baseline") is not None:  # (it would be reported, not used)
        target = str(cfg.baseline.get("_target_", "the baseline")).rsplit(".", 1)[-1]
        raise ConfigError(
            f"trainer.k={cfg.trainer.k}: APCA(k) makes a coagent network's groups of nodes "
            f"take turns, and a baseline ({target}) has none; use trainer.k=0"
        )
    _at_least(cfg, "trainer.episodes", 1)
    _at_least(cfg, "trainer.trials", 1)
    _at_least(cfg, "trainer.episode_step_cap", 1, optional=True)
    _at_least(cfg, "trainer.failure_steps", 1, optional=True)
    _at_least(cfg, "trainer.trial_step_cap", 1, optional=True)
    _at_least(cfg, "trainer.checkpoint_every", 0)
    _at_least(cfg, "trainer.stop_after_episodes", 1, optional=True)
    _at_least(cfg, "trainer.eval_every", 0)
    _at_least(cfg, "trainer.eval_episodes", 1)
    _at_least(cfg, "trainer.eval_step_cap", 1)
    _at_least(cfg, "trainer.param_check_every", 0)
    _at_least(cfg, "logger.histogram_every", 0)
    _at_least(cfg, "logger.image_every", 0)
    _at_least(cfg, "threads", 1)
    if not 0 <= cfg.seed <= MAX_SEED:
        raise ConfigError(f"seed must be an integer in [0, 2**32 - 1], got {cfg.seed}")
    if cfg.logger.flush_secs < 0:
        raise ConfigError(f"logger.flush_secs must be >= 0, got {cfg.logger.flush_secs}")
    bare = import_env_module(cfg.env.id, allow)
    try:
        check_env_id(bare)
    except ValueError as error:
        raise ConfigError(f"{error}{_env_id_hint(cfg.env.id)}") from None
    _check_bounds(cfg)
    try:
        device = torch.device(cfg.device)
    except RuntimeError as error:
        raise ConfigError(f"device: {error}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device!r} but CUDA is not available on this machine")
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(f"device must be 'cpu' or 'cuda[:N]', got {cfg.device!r}")
    if cfg.trainer.resume is not None:
        checkpoint = Path(cfg.trainer.resume) / "checkpoint.pt"
        if not checkpoint.is_file():
            raise ConfigError(f"trainer.resume: no checkpoint at {checkpoint}")
    check_targets(container["network"], "network", allow)
    if container.get("baseline") is not None:
        check_targets(container["baseline"], "baseline", allow)


def _check_bounds(cfg: DictConfig) -> None:
    low, high = cfg.env.obs_low, cfg.env.obs_high
    if (low is None) != (high is None):
        raise ConfigError("env.obs_low and env.obs_high must be given together")
    if low is None:
        return
    if len(low) != len(high):
        raise ConfigError(
            f"env.obs_low has {len(low)} values but env.obs_high has {len(high)}; give one "
            "bound per observation dimension in each"
        )
    for index, (lo, hi) in enumerate(zip(low, high, strict=True)):
        if not lo < hi:
            raise ConfigError(
                f"env.obs_low[{index}] = {lo} must be below env.obs_high[{index}] = {hi}"
            )


# -- checks of the built env and learner -------------------------------------------------------
def check_env(cfg: DictConfig, env) -> None:
    """Check the observation bounds against the built env's observation space."""
    from gymnasium import spaces

    space = env.single_observation_space
    if cfg.env.obs_low is None or not isinstance(space, spaces.Box):
        return
    size = int(np.prod(space.shape))
    for key in ("obs_low", "obs_high"):
        if len(cfg.env[key]) != size:
            raise ConfigError(
                f"env.{key} has {len(cfg.env[key])} values but {cfg.env.id}'s observations "
                f"have {size} (shape {tuple(space.shape)}); give one bound per dimension"
            )


#: words of a learner's error about observation bounds (the hint is about nothing else)
_BOUNDS_ERROR = re.compile(r"bound|finite|obs_low|obs_high", re.IGNORECASE)


def unbounded_hint(cfg: DictConfig, env, error: BaseException | str = "") -> str | None:
    """For a learner that failed to build over an unbounded space: what to do about it.

    Given only where it is true and relevant: ``error`` is about bounds, the
    observation space is unbounded, and either no ``env.obs_low`` is set or
    the learner's config does not read it (no ``obs_low`` key in it). An
    unrelated error (``network.features.gamma=2.0``) gets no hint.
    """
    from gymnasium import spaces

    space = env.single_observation_space
    if not isinstance(space, spaces.Box) or not _BOUNDS_ERROR.search(str(error)):
        return None
    low, high = np.asarray(space.low).ravel(), np.asarray(space.high).ravel()
    open_dims = [i for i in range(low.size) if not (np.isfinite(low[i]) and np.isfinite(high[i]))]
    if not open_dims:
        return None
    if cfg.env.obs_low is None:
        return (
            f"{cfg.env.id}'s observation space is unbounded in dimensions {open_dims}, so the "
            f"bases cannot scale it: set env.obs_low and env.obs_high ({low.size} numbers each; "
            "values outside are clipped)"
        )
    key = learner_key(cfg)
    if _reads_obs_low(OmegaConf.to_container(cfg[key], resolve=False)):
        return None
    return (
        f"{cfg.env.id}'s observation space is unbounded in dimensions {open_dims}; env.obs_low "
        f"and env.obs_high are set, but the {key} config does not read them "
        "(GenericNetwork and the baselines take obs_low: ${env.obs_low})"
    )


def _reads_obs_low(node: Any) -> bool:
    """Whether a learner config sets an ``obs_low`` anywhere (read from env.obs_low or given)."""
    if isinstance(node, dict):
        return any(
            (key == "obs_low" and value is not None) or _reads_obs_low(value)
            for key, value in node.items()
        )
    if isinstance(node, list):
        return any(_reads_obs_low(item) for item in node)
    return False


def resolve_primitives_node(cfg: DictConfig, learner) -> str | None:
    """``logger.primitives_node`` checked against the learner's nodes (``auto`` resolved).

    Raises:
        ConfigError: a named node that does not exist or holds no motor primitives.
    """
    name = cfg.logger.primitives_node
    nodes = getattr(learner, "nodes", None) or {}
    if name is None:
        return None
    if name == "auto":
        node = nodes["primitives"] if "primitives" in nodes else None  # noqa: SIM401 (ModuleDict)
        return "primitives" if node is not None and hasattr(node, "probabilities") else None
    if name not in nodes:
        known = ", ".join(sorted(nodes)) or "none"
        raise ConfigError(
            f"logger.primitives_node: the learner has no node {name!r} (nodes: {known}); "
            "use auto, null or one of those"
        )
    if not hasattr(nodes[name], "probabilities"):
        raise ConfigError(
            f"logger.primitives_node: node {name!r} ({type(nodes[name]).__name__}) holds no "
            "motor primitives (no firing probabilities to draw); use auto or null"
        )
    return name


def check_learner(cfg: DictConfig, learner) -> None:
    """Checks that need the built learner."""
    resolve_primitives_node(cfg, learner)
