"""The episodes in progress of ``B`` copies: what a row of ``metrics.jsonl`` is made of.

:class:`EpisodeStats` accumulates, per copy and on tensors (no host
synchronisation per step), the steps, the undiscounted return, the task's
per-step metrics (:mod:`coagents.task`), its per-episode start values and the
mean absolute learning signals, and turns them into rows when episodes end.
The training loop and the evaluation loop both use it.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from coagents.task import TaskSpec, info_value


class EpisodeStats:
    """Accumulators ``[B]`` of the episodes in progress.

    Attributes:
        steps: int64 ``[B]``, steps so far.
        returns: float64 ``[B]``, undiscounted return so far.
        sums: float64 ``[B]`` per step metric (the sum of ``info[key]``).
        start: float64 ``[B]`` per start metric (the episode's start value).
        td: float64 ``[B]`` per learning signal (sum of per-step mean ``|delta|``).
    """

    def __init__(self, batch: int, device: torch.device, task: TaskSpec) -> None:
        f64 = dict(device=device, dtype=torch.float64)
        self.task, self.device = task, device
        self.steps = torch.zeros(batch, dtype=torch.long, device=device)
        self.returns = torch.zeros(batch, **f64)
        self.sums = {m.key: torch.zeros(batch, **f64) for m in task.step_metrics}
        self.start = {m.key: torch.zeros(batch, **f64) for m in task.start_metrics}
        self.td: dict[str, torch.Tensor] = {}
        self._checked = not self.sums
        self._keys = [(key, "_" + key) for key in self.sums]

    # -- per step (the hot path: in-place tensor work only) ----------------------------------
    def add(self, reward: torch.Tensor, info: dict, live: torch.Tensor, live_f: torch.Tensor):
        """Count one step of the live copies (``live`` bool ``[B]``; ``live_f`` it as float64)."""
        self.steps += live
        self.returns += reward * live
        plain = "final_info" not in info
        for key, mask in self._keys:
            value = info.get(key)
            if not (plain and type(value) is torch.Tensor and mask not in info):
                value = info_value(info, key, self.device)  # masks, final_info, arrays
            if value is None:
                if not self._checked:
                    raise ValueError(
                        f"task {self.task.name!r}: metric {key!r} needs info[{key!r}] from "
                        f"env.step, but the environment did not report it (info keys: "
                        f"{sorted(info)})"
                    )
                continue
            self.sums[key].addcmul_(value, live_f)
        self._checked = True

    def add_signals(self, signals: dict[str, torch.Tensor], live: torch.Tensor):
        """Add each signal's per-copy mean ``|delta|``; returns their sum over copies (a tensor)."""
        total = 0.0
        for name, delta in signals.items():
            per_trial = delta.abs().reshape(delta.shape[0], -1).mean(-1).double()
            if name not in self.td:
                self.td[name] = torch.zeros_like(per_trial)
            self.td[name] += per_trial * live
            total = total + per_trial.sum()
        return total

    # -- at episode ends -----------------------------------------------------------------
    def set_start(self, values: dict[str, torch.Tensor], mask: torch.Tensor) -> None:
        """Record start values for the copies in ``mask`` (bool ``[B]``)."""
        for m in self.task.start_metrics:
            if m.key not in values:
                raise ValueError(
                    f"task {self.task.name!r}: episode_start() returned no {m.key!r} "
                    f"(got {sorted(values)})"
                )
            value = torch.as_tensor(values[m.key], device=self.device).to(torch.float64)
            self.start[m.key] = torch.where(mask.to(self.device), value, self.start[m.key])

    def clear(self, mask: torch.Tensor) -> None:
        """Zero the accumulators of the copies in ``mask`` (their next episode starts)."""
        keep = ~mask.to(self.device)
        self.steps *= keep
        self.returns *= keep
        for value in (*self.sums.values(), *self.td.values()):
            value *= keep

    def rows(self, trials: list[int], fields: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
        """One row per trial in ``trials``: ``fields[trial]`` (the row's head), then the figures.

        Columns after the head: ``steps``, ``return`` first (inserted after
        ``episode``), then the task's metrics in their declared order
        (``"mean"``: sum / steps; ``"sum"``; ``"start"``), then ``td_abs/<name>``.
        """
        steps, returns = self.steps.tolist(), self.returns.tolist()
        sums = {k: v.tolist() for k, v in self.sums.items()}
        start = {k: v.tolist() for k, v in self.start.items()}
        td = {k: v.tolist() for k, v in self.td.items()}
        out = []
        for trial in trials:
            n = steps[trial]
            head = dict(fields[trial])
            row: dict[str, Any] = {}
            for key, value in head.items():
                row[key] = value
                if key == "episode":
                    row["steps"], row["return"] = n, returns[trial]
            for m in self.task.metrics:
                if m.reduce == "start":
                    row[m.key] = start[m.key][trial]
                elif m.reduce == "mean":
                    row[m.key] = sums[m.key][trial] / max(n, 1)
                else:
                    row[m.key] = sums[m.key][trial]
            for name, values in td.items():
                row[f"td_abs/{name}"] = values[trial] / max(n, 1)
            out.append(row)
        return out

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "returns": self.returns,
            "sums": dict(self.sums),
            "start": dict(self.start),
            "td": dict(self.td),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        to = dict(device=self.device)
        self.steps = state["steps"].to(**to)
        self.returns = state["returns"].to(**to)
        for group in ("sums", "start"):
            mine = getattr(self, group)
            saved = state[group]
            missing = set(mine) - set(saved)
            if missing:
                raise ValueError(
                    f"the checkpoint has no accumulators for the task metrics {sorted(missing)}; "
                    "it was written for another task or by an older trainer"
                )
            for key in mine:
                mine[key] = saved[key].to(**to)
        self.td = {k: v.to(**to) for k, v in state["td"].items()}


def finite_sum(total) -> bool:
    """Whether a sum of signals (a tensor or 0.0) is finite: one host synchronisation."""
    return math.isfinite(float(total))
