"""The TensorBoard logger's fast paths write what TensorBoard's own code writes.

``add_scalar`` builds the protos of ``torch.utils.tensorboard.summary.scalar``
without numpy, and ``masked_crc32c`` (the ``crc32c`` package) replaces the
pure-Python checksum of TensorBoard's event writer: both are held to
TensorBoard's functions byte for byte, and an event file written with them is
read back by TensorBoard's reader, which checks every record's checksum.
"""

from __future__ import annotations

import math
import random

import pytest
import torch
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.compat.tensorflow_stub import pywrap_tensorflow
from torch.utils.tensorboard.summary import scalar

from coagents.logger import RunLogger, add_scalar, masked_crc32c, use_fast_checksums

VALUES = [0, 1, -7, 2**40, True, False, 0.0, -0.0, 2.5, 1e-45, 3.4e38, 1e39, -1e300]
VALUES += [math.inf, -math.inf, math.nan, torch.tensor(1.25), torch.tensor([3])]


@pytest.mark.parametrize("value", VALUES, ids=repr)
def test_add_scalar_adds_the_protos_of_torch_scalar(value):
    mine = Summary()
    add_scalar(mine, "charts/x", value)
    assert mine.SerializeToString() == scalar("charts/x", value).SerializeToString()


def test_several_scalars_in_one_summary_keep_their_order():
    mine, pairs = Summary(), [("a", 1), ("b", 2.5), ("c", torch.tensor(3.0)), ("a", True)]
    for tag, value in pairs:
        add_scalar(mine, tag, value)
    theirs = Summary(value=[v for tag, value in pairs for v in scalar(tag, value).value])
    assert mine.SerializeToString() == theirs.SerializeToString()


def test_a_value_scalar_cannot_take_fails_as_in_scalar_and_adds_nothing():
    for bad in ("fast", 10**400):
        with pytest.raises(Exception):  # noqa: B017  (whatever scalar raises, the caller records)
            scalar("charts/x", bad)
        mine = Summary()
        add_scalar(mine, "charts/ok", 1.0)
        with pytest.raises(Exception):  # noqa: B017
            add_scalar(mine, "charts/x", bad)
        assert [v.tag for v in mine.value] == ["charts/ok"]


def test_masked_crc32c_is_tensorboards_checksum():
    rng = random.Random(3)
    for n in [*range(70), 400, 4096, 100_003]:
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert masked_crc32c(data) == pywrap_tensorflow.masked_crc32c(data), n


def test_events_written_with_the_fast_checksums_read_back(tmp_path):
    assert use_fast_checksums()
    log = RunLogger(tmp_path)
    for step in range(50):
        log.scalar("charts/episode_steps", float(step) * 1.5, step)
    log.histogram("coagents/w", torch.randn(1000), 3)
    log.close()
    (path,) = (tmp_path / "tb").glob("events.out.tfevents.*")
    seen = {}
    for event in EventFileLoader(str(path)).Load():  # (raises on a record's bad checksum)
        for value in event.summary.value:
            seen.setdefault(value.tag, []).append(event.step)
    assert seen["charts/episode_steps"] == list(range(50))
    assert seen["coagents/w"] == [3]
