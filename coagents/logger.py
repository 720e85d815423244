"""TensorBoard logging for a run (``torch.utils.tensorboard``).

Tags are grouped: ``charts/...`` (episode statistics, speed, steps per
second), ``trials/...`` (the same per trial), ``losses/...`` (TD errors),
``coagents/<node>/...`` (histograms of each node's parameters and per-unit
hyperparameters, primitive speeds), ``images/...``. The x-axis is always the
global step (batch steps; every trial steps once per batch step).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

TB_DIR = "tb"


class RunLogger:
    """Routes scalars, histograms, images and text to one event file.

    Args:
        run_dir: the run directory; events go to ``run_dir/tb``.
        enabled: ``False`` makes every call a no-op.
        purge_step: on resume, the global step of the checkpoint: events the
            interrupted run wrote after it are discarded by TensorBoard.
        flush_secs: the shortest time between flushes at episode ends.
    """

    def __init__(
        self,
        run_dir: str | Path,
        enabled: bool = True,
        purge_step: int | None = None,
        flush_secs: float = 2.0,
    ) -> None:
        self.enabled = enabled
        self.flush_secs = flush_secs
        self._last_flush = 0.0
        self.writer = None
        if enabled:
            from torch.utils.tensorboard import SummaryWriter

            self.log_dir = Path(run_dir) / TB_DIR
            self.writer = SummaryWriter(
                str(self.log_dir), purge_step=purge_step, flush_secs=max(flush_secs, 1.0)
            )

    def scalar(self, tag: str, value: float, step: int) -> None:
        if self.writer is not None:
            self.writer.add_scalar(tag, value, step)

    def histogram(self, tag: str, values: torch.Tensor, step: int) -> None:
        if self.writer is not None and values.numel() > 0:
            values = values.detach().float().flatten().cpu()
            if torch.isfinite(values).all():
                self.writer.add_histogram(tag, values, step)

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """``image``: uint8 ``[H, W, 3]``."""
        if self.writer is not None and image is not None:
            self.writer.add_image(tag, image, step, dataformats="HWC")

    def text(self, tag: str, text: str, step: int = 0) -> None:
        if self.writer is not None:
            self.writer.add_text(tag, text, step)

    def hparams(self, params: dict, metrics: dict) -> None:
        """Record the run's parameters with its final metrics (TensorBoard's HParams tab)."""
        if self.writer is None:
            return
        from torch.utils.tensorboard.summary import hparams

        exp, ssi, sei = hparams(params, metrics)
        for summary in (exp, ssi, sei):
            self.writer.file_writer.add_summary(summary)
        for key, value in metrics.items():
            self.writer.add_scalar(key, value)

    def flush(self, force: bool = False) -> None:
        """Flush, at most once per ``flush_secs`` unless ``force``."""
        if self.writer is None:
            return
        now = time.monotonic()
        if force or now - self._last_flush >= self.flush_secs:
            self.writer.flush()
            self._last_flush = now

    def close(self) -> None:
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
            self.writer = None
