"""Build ``_target_`` configs, but only of classes the project allows.

Hydra's ``instantiate`` imports and calls whatever a ``_target_`` names, so a
config file is code: a shared YAML, or the ``.hydra/config.yaml`` of a run
directory someone sends, could name ``torch.load`` or ``os.system``. Here a
config is data. A ``_target_`` may name

1. one of the project's building blocks: the public classes of
   ``coagents.units``, ``coagents.nodes``, ``coagents.baselines``, the
   hyperparameter distributions of ``coagents.hyper``, ``coagents.bases.Basis``,
   ``coagents.network.CoagentNetwork`` (and its ``Node`` spec),
   ``coagents.generic.GenericNetwork``, ``coagents.apca.APCASchedule``, under
   their public or their defining module's name (``coagents.units.QLambda`` or
   ``coagents.units.q_lambda.QLambda``); or
2. a name the user allows explicitly (:class:`AllowList`): an exact dotted
   name (``my_pkg.units.MyUnit``) or a package (``my_pkg.*``: any class or
   function defined in ``my_pkg`` or below it). ``train.py`` takes these from
   ``allow_targets=[...]`` on the command line and from the environment
   variable ``COAGENTS_ALLOW_TARGETS`` (comma-separated), never from a config
   file, so a shared config cannot allow itself anything.

A target is checked as text first, and nothing is imported for a refused one
(importing a module runs its code). An allowed target is then resolved, and a
project target must resolve to the allowed class itself: a path through a
module attribute (``coagents.units.q_lambda.torch.load``) is refused, and so is
a package pattern's name whose object is defined outside the package.

The same list decides which modules the ``module:Id`` form of an env id may
import (:meth:`AllowList.allows_module`).
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from coagents.errors import ConfigError

#: the environment variable listing extra allowed targets (comma- or space-separated)
ALLOW_ENV = "COAGENTS_ALLOW_TARGETS"

#: packages whose public classes (``__all__``) are the project's building blocks
_PACKAGES = ("coagents", "coagents.units", "coagents.nodes", "coagents.baselines")
#: single classes outside those packages' ``__all__``
_CLASSES = (
    "coagents.network.CoagentNetwork",
    "coagents.network.Wire",  # one entry of a network spec (formerly coagents.network.Node)
    "coagents.network.Node",
    "coagents.generic.GenericNetwork",
    "coagents.bases.Basis",
    "coagents.apca.APCASchedule",
    "coagents.hyper.Fixed",
    "coagents.hyper.Uniform",
    "coagents.hyper.LogUniform",
    "coagents.hyper.Choice",
)
_DOTTED = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*(\.\*)?$")


@cache
def project_targets() -> dict[str, type]:
    """``{dotted name: class}`` of every project building block, under each of its names."""
    out: dict[str, type] = {}

    def add(name: str, obj: Any) -> None:
        module = getattr(obj, "__module__", "") or ""
        if not inspect.isclass(obj) or not module.startswith(("coagents.", "envs.")):
            return
        out[name] = obj
        out[f"{module}.{obj.__qualname__}"] = obj

    for package in _PACKAGES:
        mod = importlib.import_module(package)
        for name in getattr(mod, "__all__", ()):
            add(f"{package}.{name}", getattr(mod, name))
    for dotted in _CLASSES:
        module, _, name = dotted.rpartition(".")
        try:  # a name this version of the project does not (or no longer) define: skipped
            obj = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError):
            continue
        add(dotted, obj)
    return out


@dataclass(frozen=True)
class AllowList:
    """What a config may build beyond the project's own classes.

    Args:
        extra: exact dotted names (``my_pkg.units.MyUnit``) and packages
            (``my_pkg.*``).
    """

    extra: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for entry in self.extra:
            if not _DOTTED.match(entry):
                raise ConfigError(
                    f"allow_targets: {entry!r} is not a dotted name (my_pkg.MyClass) or a "
                    "package pattern (my_pkg.*)"
                )

    @classmethod
    def from_sources(cls, *lists: Iterable[str], environ: Mapping[str, str] | None = None):
        """The entries of ``lists`` plus those of ``$COAGENTS_ALLOW_TARGETS``."""
        environ = os.environ if environ is None else environ
        entries = [e for e in re.split(r"[,\s]+", environ.get(ALLOW_ENV, "")) if e]
        for more in lists:
            entries.extend(str(e) for e in more)
        return cls(tuple(dict.fromkeys(entries)))

    def with_extra(self, *entries: str) -> AllowList:
        return AllowList(tuple(dict.fromkeys((*self.extra, *entries))))

    # -- text-level checks (nothing imported) -------------------------------------------
    def _user_entry(self, target: str) -> str | None:
        for entry in self.extra:
            if entry == target:
                return entry
            if entry.endswith(".*") and target.startswith(entry[:-1]):
                return entry
        return None

    def allows_module(self, module: str) -> bool:
        """Whether the ``module:Id`` form of an env id may import ``module``."""
        if module == "envs" or module.startswith("envs."):
            return True  # the project's own environments
        for entry in self.extra:
            package = entry[:-2] if entry.endswith(".*") else entry
            if module == package or (entry.endswith(".*") and module.startswith(package + ".")):
                return True
        return False

    # -- the check ------------------------------------------------------------------------
    def resolve(self, target: Any, key: str) -> Any:
        """The object ``target`` names, if allowed; else :class:`ConfigError` naming ``key``."""
        from hydra._internal.utils import _locate

        if not isinstance(target, str):
            raise ConfigError(f"{key}: a _target_ must be a dotted name, got {target!r}")
        project = project_targets()
        entry = None if target in project else self._user_entry(target)
        if target not in project and entry is None and target.startswith(("coagents.", "envs.")):
            close = difflib.get_close_matches(target, list(project), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"{key}: {target!r} is not one of the project's classes{hint}")
        if target not in project and entry is None:
            raise ConfigError(
                f"{key}: {target!r} is not an allowed target. A config may build only the "
                "project's own classes (coagents.units, coagents.nodes, coagents.baselines, "
                "coagents.hyper, coagents.network, coagents.generic) and targets you allow "
                f"explicitly: allow_targets=[{target}] on the command line or "
                f"{ALLOW_ENV}={target} in the environment"
            )
        try:
            obj = _locate(target)
        except Exception as error:  # ImportError, AttributeError, ...
            message = " ".join(str(error).split())
            raise ConfigError(f"{key}: cannot import {target!r}: {message}") from None
        if target in project:
            if obj is not project[target]:
                raise ConfigError(f"{key}: {target!r} does not resolve to the project's class")
        elif entry.endswith(".*"):
            module = getattr(obj, "__module__", None) or ""
            package = entry[:-2]
            if not (callable(obj) and (module == package or module.startswith(package + "."))):
                raise ConfigError(
                    f"{key}: {target!r} resolves to {obj!r}, which is not defined in the "
                    f"allowed package {package!r}"
                )
        return obj


def plain(config: Any, key: str) -> Any:
    """``config`` as plain containers with every interpolation resolved (what gets built)."""
    if isinstance(config, DictConfig | ListConfig):
        try:
            return OmegaConf.to_container(config, resolve=True)
        except Exception as error:  # an interpolation that does not resolve
            raise ConfigError(f"{key}: {error}") from None
    return config


def check_targets(node: Any, key: str, allow: AllowList | None = None) -> None:
    """Check every ``_target_`` under ``node`` (interpolations resolved); raise naming its key."""
    allow = allow or AllowList()
    node = plain(node, key)
    if isinstance(node, Mapping):
        for child_key, child in node.items():
            if child_key == "_target_":
                allow.resolve(child, f"{key}._target_")
            else:
                check_targets(child, f"{key}.{child_key}", allow)
    elif isinstance(node, list | tuple):
        for index, child in enumerate(node):
            check_targets(child, f"{key}[{index}]", allow)


def safe_instantiate(config: Any, key: str, allow: AllowList | None = None, **kwargs: Any) -> Any:
    """``hydra.utils.instantiate`` of ``config`` after :func:`check_targets`.

    The check and the build see the same plain, resolved containers.

    Raises:
        ConfigError: naming the first refused or unimportable target's key.
    """
    from hydra.utils import instantiate

    config = plain(config, key)
    check_targets(config, key, allow)
    return instantiate(config, **kwargs)
