"""What a task tells the trainer: its metrics, its labels and its pictures.

The trainer (:mod:`coagents.trainer`) knows no task. Whatever a task wants
recorded beyond the return and the episode length comes through one small
object, the **task hook**, found in this order:

1. the ``task=`` argument of :class:`~coagents.trainer.Trainer`;
2. a method ``task_hook()`` of the vector environment (``env.unwrapped`` of
   the :class:`~coagents.vector_env.TorchVectorEnv`), or, for a Gymnasium
   ``SyncVectorEnv``, of its first copy's ``unwrapped`` env;
3. otherwise :class:`Task`: return and episode length only.

A hook is duck-typed (the task's package need not import this module); every
attribute is optional:

``name: str``
    shown in ``task.json`` (default: the hook's class name).
``goal: bool``
    episodes end by reaching a goal, so lengths are labelled "steps to goal";
    otherwise "episode length" (default ``False``).
``metrics: Mapping[str, Mapping]``
    extra per-episode columns of ``metrics.jsonl``, ``key -> {"reduce": ...,
    "tag": ..., "label": ...}``:

    - ``"reduce": "mean"`` or ``"sum"``: the env reports a number per copy and
      step as ``info[key]`` (``[B]``, tensor or array; a Gymnasium ``_key``
      mask and ``final_info`` are honoured); the column is its mean over the
      episode's steps (or the sum);
    - ``"reduce": "start"``: the value ``episode_start(ctx)[key]`` at the
      episode's first observation;
    - ``"tag"``: the TensorBoard scalar ``charts/<tag>`` (default: the key);
    - ``"label"``: the axis label for plots (default: the key).
``episode_start(ctx) -> dict[str, Tensor [B]]``
    the ``"start"`` metrics of every copy's current episode; called after the
    first reset and after every step on which an episode ended (the trainer
    keeps the rows of the copies that just started).
``scalars(ctx) -> dict[str, float]``, ``histograms(ctx) -> dict[str, Tensor]``
    model statistics, logged under the given tags at every histogram
    interval and at the end.
``images(ctx) -> dict[str, ndarray | Figure]``
    pictures (uint8 ``[H, W, 3]`` or a matplotlib figure), logged as
    ``images/<name>`` at every image interval and at the end; a hook that
    returns ``"environment"`` replaces the trainer's plain frame of copy 0.
``summary(ctx) -> dict``
    JSON values merged into ``summary.json`` at the end.

``ctx`` is a :class:`TaskContext`. Per-step work stays on tensors: a
``"mean"``/``"sum"`` metric costs the trainer one in-place tensor operation per
step and no host synchronisation; the hook's methods run only at episode ends
and logging intervals.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

REDUCTIONS = ("mean", "sum", "start")


@dataclass(frozen=True)
class Metric:
    """One task column: its key, how an episode reduces it, its tag and label."""

    key: str
    reduce: str = "mean"
    tag: str = ""
    label: str = ""

    def __post_init__(self) -> None:
        if self.reduce not in REDUCTIONS:
            raise ValueError(
                f"task metric {self.key!r}: reduce must be one of {REDUCTIONS}, got {self.reduce!r}"
            )
        object.__setattr__(self, "tag", self.tag or self.key)
        object.__setattr__(self, "label", self.label or self.key.replace("_", " "))


@dataclass
class TaskContext:
    """What a hook's methods see.

    Attributes:
        learner: the learner being trained (or its evaluation copy).
        env: the :class:`~coagents.vector_env.TorchVectorEnv` of the trials.
        step: the global (batch) step.
        primitives_node: the name of the learner's node that holds motor
            primitives, if the run names one (``logger.primitives_node``).
    """

    learner: Any
    env: Any
    step: int = 0
    primitives_node: str | None = None


class Task:
    """The default hook: no goal, no extra metrics, no pictures."""

    name = "generic"
    goal = False
    metrics: Mapping[str, Mapping] = {}


#: the reserved columns a task metric may not reuse
RESERVED = frozenset(
    {
        "trial",
        "episode",
        "steps",
        "return",
        "terminated",
        "censored",
        "global_step",
        "wall_time",
        "round",
        "train_episodes",
    }
)


@dataclass
class TaskSpec:
    """A hook, checked and normalised (what the trainer uses)."""

    hook: Any
    name: str
    goal: bool
    metrics: list[Metric] = field(default_factory=list)

    @property
    def step_metrics(self) -> list[Metric]:
        return [m for m in self.metrics if m.reduce != "start"]

    @property
    def start_metrics(self) -> list[Metric]:
        return [m for m in self.metrics if m.reduce == "start"]

    @property
    def length_label(self) -> str:
        return "steps to goal" if self.goal else "episode length"

    def call(self, method: str, ctx: TaskContext, default):
        """``hook.method(ctx)`` if the hook has it, else ``default``."""
        function = getattr(self.hook, method, None)
        return default if function is None else function(ctx)

    def describe(self) -> dict[str, Any]:
        """The labels plots need (written to ``task.json``)."""
        return {
            "task": self.name,
            "goal": self.goal,
            "labels": {
                "steps": self.length_label,
                "return": "return",
                **{m.key: m.label for m in self.metrics},
            },
            "metrics": {
                m.key: {"reduce": m.reduce, "tag": m.tag, "label": m.label} for m in self.metrics
            },
        }


def find_hook(env) -> Any:
    """The hook an environment offers (``task_hook()``), or a :class:`Task`."""
    raw = getattr(env, "env", env)
    candidates = [getattr(raw, "unwrapped", raw)]
    copies = getattr(raw, "envs", None)
    if copies:
        candidates.append(copies[0].unwrapped)
    for candidate in candidates:
        method = getattr(candidate, "task_hook", None)
        if callable(method):
            return method()
    return Task()


def resolve_task(hook: Any) -> TaskSpec:
    """Check a hook and normalise its metrics; errors name the hook and the key."""
    name = str(getattr(hook, "name", type(hook).__name__))
    goal = getattr(hook, "goal", False)
    if not isinstance(goal, bool):
        raise TypeError(f"task hook {name!r}: goal must be a bool, got {goal!r}")
    raw = getattr(hook, "metrics", {}) or {}
    if not isinstance(raw, Mapping):
        raise TypeError(f"task hook {name!r}: metrics must be a mapping key -> options")
    metrics = []
    for key, options in raw.items():
        if not isinstance(key, str) or not key or key in RESERVED or key.startswith("td_abs/"):
            raise ValueError(
                f"task hook {name!r}: metric key {key!r} is empty or a reserved column "
                f"({sorted(RESERVED)}, td_abs/...)"
            )
        options = dict(options or {})
        unknown = set(options) - {"reduce", "tag", "label"}
        if unknown:
            raise ValueError(
                f"task hook {name!r}: metric {key!r} has unknown options {sorted(unknown)}"
            )
        try:
            metrics.append(Metric(key, **options))
        except ValueError as error:
            raise ValueError(f"task hook {name!r}: {error}") from None
    starts = any(m.reduce == "start" for m in metrics)
    if starts and getattr(hook, "episode_start", None) is None:
        raise TypeError(f"task hook {name!r}: 'start' metrics need an episode_start(ctx)")
    return TaskSpec(hook=hook, name=name, goal=goal, metrics=metrics)


def info_value(info: Mapping[str, Any], key: str, device) -> torch.Tensor | None:
    """``info[key]`` of one vector step as a float tensor ``[B]`` on ``device``.

    Rows a Gymnasium mask ``info["_" + key]`` marks absent are 0; rows whose
    episode ended take the value from ``info["final_info"]`` when it has one
    (Gymnasium's ``SyncVectorEnv`` in same-step autoreset puts the last step's
    info there and the reset's info in ``info``). ``None``: not reported.
    """
    value = info.get(key)
    final = info.get("final_info")
    if isinstance(value, torch.Tensor) and final is None and ("_" + key) not in info:
        return value  # the common path for torch envs: nothing to convert
    out = None
    if value is not None:
        out = torch.as_tensor(value, device=device).to(torch.float64)
        mask = info.get("_" + key)
        if mask is not None:
            out = out * torch.as_tensor(mask, device=device)
    if isinstance(final, Mapping) and key in final:
        last = torch.as_tensor(final[key], device=device).to(torch.float64)
        ended = torch.as_tensor(final.get("_" + key, info.get("_final_info")), device=device)
        if out is None:
            out = torch.zeros_like(last)
        out = torch.where(ended.bool(), last, out)
    return out
