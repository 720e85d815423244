"""TensorBoard logging for a run (``torch.utils.tensorboard``).

Tags are grouped: ``charts/...`` (episode statistics: ``episode_steps``,
``episode_return``, ``episodes``, ``steps_per_second`` and the task's own
metrics, e.g. the LIDAR room's ``commanded_speed``), ``trials/...`` (steps
and return per trial, zero-padded: ``trials/episode_steps/07``),
``losses/...`` (mean absolute TD errors), ``eval/...`` (greedy evaluation
episodes), ``coagents/<node>/...`` (histograms of each node's parameters;
its constant hyperparameters once, at step 0), task statistics (e.g.
``coagents/primitives/expected_speed/03``), ``images/...``; the run's
constant settings (and the network's hyperparameters) once, as HParams. The
x-axis is always the global step (batch steps; every trial steps once per
batch step).

Logging never stops a run: a call that fails (e.g. TensorBoard's histogram of
finite but huge values) is retried where a safer form exists, otherwise
skipped with a warning, and recorded in :attr:`RunLogger.errors` (the trainer
copies them into ``summary.json``).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import torch

try:  # (a dependency; without it TensorBoard's own, slower, checksum is used)
    import crc32c
except ImportError:  # pragma: no cover
    crc32c = None

TB_DIR = "tb"


def padded(index: int, count: int) -> str:
    """``index`` zero-padded to the width of ``count - 1`` (at least 2): tags sort in order."""
    return f"{index:0{max(2, len(str(max(count - 1, 0))))}d}"


def masked_crc32c(data: bytes) -> int:
    """The masked CRC-32C a TFRecord (a TensorBoard event file record) carries, from
    the ``crc32c`` package: the value of TensorBoard's own pure-Python function."""
    x = crc32c.crc32c(data)
    return ((((x >> 15) | (x << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


def use_fast_checksums() -> bool:
    """Make TensorBoard's event writer checksum its records with :func:`masked_crc32c`.

    TensorBoard's writer computes each record's CRC-32C in pure Python, byte by
    byte: tens of microseconds for a step's event of scalars, on its writer
    thread, which holds the interpreter's lock meanwhile, so the training loop
    waits; the ``crc32c`` package computes the same value in C. Returns
    whether it is in use (not where the package or TensorBoard's writer module
    is missing: their checksums are the same, only slower).
    """
    if crc32c is None:
        return False
    try:
        from tensorboard.summary.writer import record_writer
    except ImportError:
        return False
    if not callable(getattr(record_writer, "masked_crc32c", None)):
        return False
    record_writer.masked_crc32c = masked_crc32c
    return True


_PLAIN_NUMBERS = (float, int, bool)


def add_scalar(summary, tag: str, value) -> None:
    """Append to ``summary.value`` what ``torch.utils.tensorboard.summary.scalar(tag, value)``
    holds (one ``Summary.Value``); a value ``scalar`` cannot take raises and adds nothing.

    For a Python number that is ``float(value)`` in ``simple_value``, made here
    directly, in place in ``summary`` (``scalar`` goes through a numpy array,
    microseconds a value, and a proto made apart is copied into the summary;
    a dozen values per step late in a run); anything else goes to ``scalar``.
    """
    if type(value) in _PLAIN_NUMBERS:
        summary.value.add(tag=tag, simple_value=float(value))  # (float() first: may raise)
        return
    from torch.utils.tensorboard.summary import scalar

    summary.value.extend(scalar(tag, value).value)


class RunLogger:
    """Routes scalars, histograms, images and text to one event file.

    Args:
        run_dir: the run directory; events go to ``run_dir/tb``.
        enabled: ``False`` makes every call a no-op.
        purge_step: on resume, the first global step *after* the checkpoint:
            events the interrupted run wrote from that step on are discarded
            by TensorBoard (those at the checkpoint's own step were written
            before the checkpoint and are kept).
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
        self.errors: list[str] = []
        self._failed_tags: set[str] = set()
        if enabled:
            from torch.utils.tensorboard import SummaryWriter

            use_fast_checksums()

            self.log_dir = Path(run_dir) / TB_DIR
            self.writer = SummaryWriter(
                str(self.log_dir), purge_step=purge_step, flush_secs=max(flush_secs, 1.0)
            )

    def _failed(self, tag: str, error: BaseException) -> None:
        if tag in self._failed_tags:
            return
        self._failed_tags.add(tag)
        message = f"{tag}: {type(error).__name__}: {error}"
        self.errors.append(message)
        warnings.warn(f"TensorBoard logging skipped {message}", RuntimeWarning, stacklevel=3)

    def scalar(self, tag: str, value: float, step: int) -> None:
        if self.writer is not None:
            try:
                self.writer.add_scalar(tag, value, step)
            except Exception as error:  # noqa: BLE001  (logging never stops a run)
                self._failed(tag, error)

    def histogram(self, tag: str, values: torch.Tensor, step: int) -> None:
        """A histogram of the finite ``values`` (skipped if any is not finite).

        TensorBoard's default buckets end at 1e20 and fail on larger finite
        values; those are logged with numpy's ``"auto"`` bins in float64.
        """
        if self.writer is None or values.numel() == 0:
            return
        values = values.detach().flatten().cpu()
        if not bool(torch.isfinite(values).all()):
            return
        try:
            if float(values.abs().max()) < 1e20:
                self.writer.add_histogram(tag, values.float(), step)
            else:
                with np.errstate(over="ignore"):
                    self.writer.add_histogram(tag, values.double().numpy(), step, bins="auto")
        except Exception as error:  # noqa: BLE001
            self._failed(tag, error)

    def image(self, tag: str, image, step: int) -> None:
        """``image``: uint8 ``[H, W, 3]`` or a matplotlib figure (closed after drawing)."""
        if self.writer is None or image is None:
            return
        try:
            if isinstance(image, np.ndarray):
                self.writer.add_image(tag, image, step, dataformats="HWC")
            else:
                self.writer.add_figure(tag, image, step, close=True)
        except Exception as error:  # noqa: BLE001
            self._failed(tag, error)
        finally:
            if not isinstance(image, np.ndarray):
                import matplotlib.pyplot as plt

                plt.close(image)

    def text(self, tag: str, text: str, step: int = 0) -> None:
        if self.writer is not None:
            try:
                self.writer.add_text(tag, text, step)
            except Exception as error:  # noqa: BLE001
                self._failed(tag, error)

    def hparams(self, params: dict, metrics: dict) -> None:
        """Record the run's parameters with its final metrics (TensorBoard's HParams tab)."""
        if self.writer is None:
            return
        try:
            from torch.utils.tensorboard.summary import hparams

            exp, ssi, sei = hparams(params, metrics)
            for summary in (exp, ssi, sei):
                self.writer.file_writer.add_summary(summary)
            for key, value in metrics.items():
                self.writer.add_scalar(key, value)
        except Exception as error:  # noqa: BLE001
            self._failed("hparams", error)

    def flush(self, force: bool = False) -> None:
        """Flush, at most once per ``flush_secs`` unless ``force``."""
        if self.writer is None:
            return
        now = time.monotonic()
        if force or now - self._last_flush >= self.flush_secs:
            try:
                self.writer.flush()
            except Exception as error:  # noqa: BLE001
                self._failed("flush", error)
            self._last_flush = now

    def close(self) -> None:
        if self.writer is not None:
            try:
                self.writer.flush()
                self.writer.close()
            except Exception as error:  # noqa: BLE001
                self._failed("close", error)
            self.writer = None
