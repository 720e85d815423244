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

from coagents.signal_means import signal_means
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
        self._scratch: dict[tuple, _SignalScratch] = {}  # add_signals' buffers, by names
        self._checked = not self.sums
        self._keys = [(key, "_" + key) for key in self.sums]

    # -- per step (the hot path: in-place tensor work only) ----------------------------------
    def add(self, reward: torch.Tensor, info: dict, live: torch.Tensor, live_f: torch.Tensor):
        """Count one step of the live copies (``live`` bool ``[B]``; ``live_f`` it as float64)."""
        self.steps += live
        self.returns.addcmul_(reward, live_f)  # (= reward * live, widened: exact)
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

    def add_signals(
        self,
        signals: dict[str, torch.Tensor] | tuple[str, ...],
        live_f: torch.Tensor,
        means: torch.Tensor | None = None,
    ):
        """Add each signal's per-copy mean ``|delta|`` (``live_f``: the live copies as float64
        ``[B]``); returns their sum over copies and signals (a float64 tensor, or 0.0).

        ``means``: the learner's own table of them (float64 ``[len(signals), B]``,
        rows in the signals' order; a fused network's ``act_learn(...,
        signal_means=True)`` makes it in C), with ``signals`` the signals or only
        their names. Else they are computed here from the signals as
        :func:`coagents.signal_means.signal_means` defines them, into buffers
        kept from step to step (the hot path: per signal ``|delta|`` and its
        float64 mean, for one value per copy ``|delta|`` alone). Then one update
        of every total and one sum. Multiplying by 1.0 or 0.0 is exact.
        """
        if not signals:
            return 0.0
        names = tuple(signals)
        scratch = self._scratch.get(names)
        if scratch is None or not scratch.fits(signals, means):
            batch = len(self.steps)
            scratch = self._scratch[names] = _SignalScratch(names, signals, means, batch)
        if means is None:
            means = scratch.means(signals)
        scratch.accumulate(self.td, means, live_f)
        return means.sum()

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


class _SignalScratch:
    """:meth:`EpisodeStats.add_signals`' buffers for one set of signals: the float64
    totals ``[n_signals, B]`` (their rows are the ``td`` entries, so that one
    operation updates every total) and, for signals without a table of means
    from the learner, the table ``[n_signals, B]`` and the buffers ``|delta|`` is
    written to (``[B, numel]`` in the signal's dtype; none for one value per
    copy, whose ``|delta|`` goes to its row of the table, widened)."""

    def __init__(self, names: tuple[str, ...], signals, means, batch: int) -> None:
        n, B = len(names), batch
        self.names = names
        self.given = means is not None
        if self.given:
            if means.shape != (n, B) or means.dtype != torch.float64:
                raise ValueError(
                    f"the learner's table of signal means must be float64 [{n}, {B}] (a row "
                    f"per signal returned, {list(names)}), got {means.dtype} {list(means.shape)}"
                )
            self.device, self.shapes = means.device, None
        elif not isinstance(signals, dict):
            raise TypeError(
                f"add_signals() got the names {list(names)} without the table of their means; "
                "pass the signals themselves, or means="
            )
        else:
            deltas = list(signals.values())
            self.device = deltas[0].device
            self.shapes = [(d.shape, d.dtype, d.device) for d in deltas]
        self.totals = torch.zeros((n, B), dtype=torch.float64, device=self.device)
        self.total_rows = list(self.totals)
        self.table = self.abs_out = None
        if self.given or len({d.device for d in deltas}) > 1:
            return  # (signals on several devices: signal_means, moved to the first's)
        self.table = torch.empty((n, B), dtype=torch.float64, device=self.device)
        self.rows = list(self.table)
        self.reduce = [d[0].numel() > 1 for d in deltas]
        self.abs_out = [
            torch.empty((B, d[0].numel()), dtype=d.dtype, device=d.device) if reduce else None
            for d, reduce in zip(deltas, self.reduce, strict=True)
        ]

    def fits(self, signals, means: torch.Tensor | None) -> bool:
        if means is not None:  # (only the table's shape, dtype and device matter then)
            return (
                self.given
                and means.shape == self.totals.shape
                and means.dtype == torch.float64
                and means.device == self.device
            )
        return (
            not self.given
            and isinstance(signals, dict)
            and self.shapes == [(d.shape, d.dtype, d.device) for d in signals.values()]
        )

    def means(self, signals: dict[str, torch.Tensor]) -> torch.Tensor:
        """The table of mean ``|delta|`` ``[n_signals, B]`` (float64) of ``signals``."""
        if self.table is None:
            return signal_means(signals, len(self.totals[0]))
        buffers = (self.abs_out, self.rows, self.reduce)
        for delta, out, row, reduce in zip(signals.values(), *buffers, strict=True):
            if not reduce:  # one value per copy: |delta| is its mean (widened: exact)
                torch.linalg.vector_norm(delta.reshape(-1, 1), 1, -1, dtype=torch.float64, out=row)
                continue
            torch.abs(delta if delta.dim() == 2 else delta.reshape(out.shape), out=out)
            torch.mean(out, -1, dtype=torch.float64, out=row)
        return self.table

    def accumulate(self, td: dict[str, torch.Tensor], means: torch.Tensor, live_f) -> None:
        """``td[name] += means[i] * live_f`` for every signal. The totals ``td`` holds are
        the rows of this scratch's ``[n_signals, B]`` tensor; any other (a loaded state, or
        another signal set's) is first copied into its row and replaced by it."""
        for name, row in zip(self.names, self.total_rows, strict=True):
            total = td.get(name)
            if total is not row:
                if total is None:
                    row.zero_()
                else:
                    row.copy_(total)
                td[name] = row
        self.totals.addcmul_(means, live_f)


def finite_sum(total) -> bool:
    """Whether a sum of signals (a tensor or 0.0) is finite: one host synchronisation."""
    return math.isfinite(float(total))
