"""Check the ``hydra:`` settings of a composed config before Hydra acts on them.

Hydra builds some parts of the config itself, before ``train.py`` runs:
callbacks (any ``_target_``), the launcher and sweeper (registered plugins,
but their settings may nest ``_target_``s), the logging configs (Python's
``logging.config.dictConfig`` calls any ``class`` or ``()`` it names) and
``job.env_set`` (environment variables for the job and the processes it
starts). A config file can set all of these (an experiment with ``# @package
_global_``), so a shared YAML could run code there. ``train.py`` composes the
config as ``hydra.main`` will (``compose_or_refuse``; nothing is built or run
while composing; with ``-m``, every job of the sweep) and
:func:`check_hydra_node` refuses, naming the key:

- a callback other than ``coagents.hydra_callbacks.*`` and allowed targets;
- a ``_target_`` nested inside the launcher's or sweeper's settings that is
  not allowed;
- a logging ``class`` other than the stream, file and null handlers, the
  formatter and the filter of ``logging`` (and Hydra's ``colorlog``), or any
  ``()`` factory, unless allowed (a network handler sends the log elsewhere);
  an ``ext://NAME`` value anywhere in a logging config (``dictConfig``
  imports ``NAME``'s module to resolve it) other than ``ext://sys.stdout``
  and ``ext://sys.stderr``, unless allowed; and a handler's ``filename``
  outside the job's output directory, unless typed (a ``FileHandler`` with
  ``mode: w`` truncates whatever file it names);
- ``output_subdir`` other than null, unless typed: the project's config sets
  it null because ``train.py`` writes ``.hydra/`` itself once every check has
  passed; Hydra would write its files there before them (into a run
  directory that already holds a run, or anywhere an absolute path names);
- ``job.env_set`` of a variable that changes how programs load code
  (``LD_*``, ``DYLD_*``, ``PYTHON*``, ``PATH``), or of ``COAGENTS_ALLOW_TARGETS``
  (the job would read it as the user's own allow-list), even typed; and of
  any variable but a thread count or ``CUDA_VISIBLE_DEVICES`` unless it was
  typed on the command line (``typed``): which variables change what runs is
  open-ended (``CC`` is the compiler the native kernels are built with, run
  by the job; ``BASH_ENV``, ``XDG_CACHE_HOME``, ...);
- a launcher setting that is not plain data (sizes, times, names, paths):
  submitit's ``setup`` (shell lines of the job's script), its
  ``additional_parameters`` (any ``#SBATCH`` option: ``--export`` sets the
  job's environment), and any other key a launcher takes, unless typed or
  empty; and a string holding a control character (a newline would start a
  line of the job's script), unless typed;
- and, by :func:`check_overrides_as_typed`, ``overrides``: Hydra appends the
  command line's overrides to the lists the config holds there, and
  ``train.py`` takes those lists for what was typed (a ``module:Id`` env or a
  ``_target_`` typed is allowed), so a config that put entries in them would
  pass for the command line.

Hydra's own plugins, config search path and the primary config
(``conf/config.yaml``) are trusted: they are the installation, not data.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import PurePosixPath
from typing import Any

from omegaconf import DictConfig, OmegaConf

from coagents.errors import ConfigError
from coagents.safe_instantiate import ALLOW_ENV, AllowList, check_targets

HYDRA_ALLOW = ("coagents.hydra_callbacks.*",)
#: the logging classes a config may name (any other only if allowed)
_LOGGING_CLASSES = re.compile(
    r"^(logging\.(StreamHandler|FileHandler|NullHandler|Formatter|Filter)"
    r"|logging\.handlers\.(RotatingFileHandler|TimedRotatingFileHandler|WatchedFileHandler)"
    r"|colorlog\.[A-Za-z_]+)$"
)
#: ``ext://`` names a logging config may use (any other is imported by ``dictConfig``)
_LOGGING_EXTERNALS = ("sys.stdout", "sys.stderr")
_LOADER_VARIABLES = re.compile(r"^(LD_.*|DYLD_.*|PYTHON.*|PATH)$")
#: what a config may set through ``hydra.job.env_set`` (others only typed)
_ENV_SET_DATA = re.compile(
    r"^((OMP|MKL|OPENBLAS|NUMEXPR|VECLIB_MAXIMUM|NUMBA)_NUM_THREADS|CUDA_VISIBLE_DEVICES)$"
)
#: the launcher settings that are data (Hydra's joblib and submitit launchers); a config
#: may set these (no control characters); any other only typed on the command line
_LAUNCHER_DATA = frozenset(
    {
        # joblib
        "n_jobs", "backend", "prefer", "require", "verbose", "timeout", "pre_dispatch",
        "batch_size", "temp_folder", "max_nbytes", "mmap_mode",
        # submitit (local and slurm)
        "submitit_folder", "timeout_min", "cpus_per_task", "gpus_per_node", "tasks_per_node",
        "mem_gb", "nodes", "name", "stderr_to_stdout", "partition", "qos", "comment",
        "constraint", "exclude", "gres", "cpus_per_gpu", "gpus_per_task", "mem_per_gpu",
        "mem_per_cpu", "account", "signal_delay_s", "max_num_timeout", "array_parallelism",
    }
)  # fmt: skip
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def check_hydra_node(
    hydra: DictConfig | dict, allow: AllowList | None = None, typed: Iterable[str] = ()
) -> None:
    """Refuse the ``hydra:`` settings that would build or run code not allowed.

    ``typed``: the keys the command line set (``hydra.job.env_set.CC``,
    ``hydra.launcher.setup``; a dict's value as each of its leaves' keys).
    """
    typed = frozenset(typed)
    allow = (allow or AllowList()).with_extra(*HYDRA_ALLOW)
    node = OmegaConf.to_container(hydra, resolve=False) if isinstance(hydra, DictConfig) else hydra
    for name, callback in (node.get("callbacks") or {}).items():
        check_targets(callback, f"hydra.callbacks.{name}", allow)
    for part in ("launcher", "sweeper"):
        for key, value in (node.get(part) or {}).items():
            if key != "_target_":  # the plugin itself: Hydra accepts registered plugins only
                check_targets(value, f"hydra.{part}.{key}", allow)
    resolved = _resolved(hydra, ("launcher", "job_logging", "hydra_logging"))
    for key, value in resolved["launcher"].items():  # (as Hydra will build it)
        if key != "_target_":
            _check_launcher_setting(value, f"hydra.launcher.{key}", key in _LAUNCHER_DATA, typed)
    for part in ("job_logging", "hydra_logging"):
        _check_logging(resolved[part], f"hydra.{part}", allow, typed)
    if node.get("output_subdir") is not None and "hydra.output_subdir" not in typed:
        raise ConfigError(
            f"hydra.output_subdir: a config may set it only to null, not "
            f"{node['output_subdir']!r} (train.py writes .hydra/ itself once every check has "
            "passed; Hydra would write its files there before them); give "
            "hydra.output_subdir=... on the command line"
        )
    env_set = (node.get("job") or {}).get("env_set") or {}
    for variable in env_set:
        if _LOADER_VARIABLES.match(str(variable)):
            raise ConfigError(
                f"hydra.job.env_set.{variable}: a config may not set {variable}, which changes "
                "how the job and the processes it starts load code"
            )
        if str(variable) == ALLOW_ENV:  # (the job would read it back as the user's own list)
            raise ConfigError(
                f"hydra.job.env_set.{variable}: a config may not set {ALLOW_ENV}, which "
                "allows targets and env modules; set it in the shell, or give "
                "allow_targets=[...] on the command line"
            )
        if not _ENV_SET_DATA.match(str(variable)) and f"hydra.job.env_set.{variable}" not in typed:
            raise ConfigError(
                f"hydra.job.env_set.{variable}: a config may set only thread counts and "
                "CUDA_VISIBLE_DEVICES there (another variable may change what the job runs: CC "
                f"is the compiler it builds its kernels with); set {variable} in the shell, or "
                f"give hydra.job.env_set.{variable}=... on the command line"
            )


def _check_launcher_setting(value: Any, key: str, data: bool, typed: frozenset[str]) -> None:
    if key in typed and not isinstance(value, dict):
        return
    if isinstance(value, dict):
        for child_key, child in value.items():
            _check_launcher_setting(child, f"{key}.{child_key}", data, typed)
    elif isinstance(value, list) and data:
        for index, child in enumerate(value):
            _check_launcher_setting(child, f"{key}[{index}]", data, typed)
    elif not data and value not in (None, "", []):
        raise ConfigError(
            f"{key}: a config may not set it (a launcher setting that is not plain data may "
            "run commands or set the job's environment: submitit's setup lines run in the "
            f"job's script); give {key}=... on the command line"
        )
    elif isinstance(value, str) and _CONTROL.search(value):
        raise ConfigError(
            f"{key}: {value!r} holds a control character (a newline would start a line of the "
            "job's script); a config may not set it so, give it on the command line"
        )


#: what ``hydra.runtime.output_dir`` stands for while the config is checked (Hydra sets it
#: when the job starts: a logging file handler's default name interpolates it)
_OUTPUT_DIR = "/hydra.runtime.output_dir"


def _resolved(hydra: DictConfig | dict, parts: tuple[str, ...]) -> dict[str, Any]:
    """Each ``hydra.<part>`` with its interpolations resolved, as Hydra will hand it over
    (to ``logging.config.dictConfig``: a ``class``, ``()`` or ``ext://`` value may be
    assembled by interpolation; one that does not resolve here is refused)."""
    if isinstance(hydra, DictConfig):  # (interpolations are relative to the whole config)
        root = hydra._get_root()
        whole = OmegaConf.to_container(root, resolve=False) if root is not hydra else None
        root = OmegaConf.create(whole or {"hydra": OmegaConf.to_container(hydra, resolve=False)})
    else:
        root = OmegaConf.create({"hydra": hydra})
    if OmegaConf.select(root, "hydra.runtime.output_dir", default=None) is None:
        OmegaConf.update(root, "hydra.runtime.output_dir", _OUTPUT_DIR, force_add=True)
    resolved = {}
    for part in parts:
        try:
            node = root.hydra.get(part)
            resolved[part] = {} if node is None else OmegaConf.to_container(node, resolve=True)
        except Exception as error:  # an interpolation that does not resolve before the job
            message = " ".join(str(error).split())
            raise ConfigError(f"hydra.{part}: {message}") from None
    return resolved


def _check_logging(node: Any, key: str, allow: AllowList, typed: frozenset[str]) -> None:
    if isinstance(node, dict):
        for child_key, child in node.items():
            where = f"{key}.{child_key}"
            if child_key == "()" or (
                child_key == "class" and not _LOGGING_CLASSES.match(str(child))
            ):
                allow.resolve(child, where)  # allowed only if listed explicitly
            elif child_key == "filename" and where not in typed:
                _check_log_file(child, where)
            else:
                _check_logging(child, where, allow, typed)
    elif isinstance(node, list):
        for index, child in enumerate(node):
            _check_logging(child, f"{key}[{index}]", allow, typed)
    elif isinstance(node, str) and node.startswith("ext://"):  # (dictConfig's converter)
        name = node[len("ext://") :]
        if name not in _LOGGING_EXTERNALS:
            allow.resolve(name, key)  # allowed only if listed explicitly


def _check_log_file(filename: Any, key: str) -> None:
    """Refuse a log file outside the job's output directory (resolved, ``..`` refused)."""
    path = PurePosixPath(str(filename))
    if path.parts[:2] != PurePosixPath(_OUTPUT_DIR).parts or ".." in path.parts:
        shown = str(filename).replace(_OUTPUT_DIR, "${hydra.runtime.output_dir}")
        raise ConfigError(
            f"{key}: {shown!r} is outside the job's output directory; a config may name a "
            "log file only under ${hydra.runtime.output_dir} (a file handler truncates or "
            f"appends to the file it names); give {key}=... on the command line"
        )


def check_overrides_as_typed(hydra: DictConfig, overrides: list[str]) -> None:
    """Refuse a composed config whose ``hydra.overrides`` hold more than ``overrides``.

    ``overrides``: what was given for it (the command line's; a sweep job's), as
    Hydra will record them: the task's in ``hydra.overrides.task`` and Hydra's own
    (``hydra.*``) in ``hydra.overrides.hydra``, in order. Anything else there came
    from a config file, which would then pass for typed.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    for part, is_hydra in (("task", False), ("hydra", True)):
        given = [o.input_line for o in parsed if o.is_hydra_override() == is_hydra]
        recorded = [str(line) for line in (OmegaConf.select(hydra, f"overrides.{part}") or [])]
        if recorded != given:
            foreign = [line for line in recorded if line not in given] or recorded
            raise ConfigError(
                f"hydra.overrides.{part}: a config may not set it (Hydra records the command "
                "line's overrides there, and train.py trusts them as typed); it holds "
                f"{', '.join(map(repr, foreign[:3]))}, which the command line did not give"
            )
