"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest
import torch

from coagents import native
from tests import helpers


@pytest.fixture(params=["native", "eager"])
def both_kernels(request, monkeypatch):
    """Run a test twice: on the native kernels (where they build) and on the eager code.

    Modules opt in with ``pytestmark = pytest.mark.usefixtures("both_kernels")``;
    the eager run makes every node resolve ``kernel="auto"`` to its torch
    code, the path CUDA and float64 take; the native run fuses networks (as
    always) and also the lone populations ``tests.helpers.build_node`` builds.
    """
    if request.param == "eager":
        monkeypatch.setattr(native, "resolve", lambda *args, **kwargs: None)
    elif native.library() is None:
        pytest.skip("no C compiler: the native kernels are not built")
    else:
        monkeypatch.setattr(helpers, "FUSE", True)
    return request.param


@pytest.fixture(scope="module")
def single_threaded_torch():
    """Torch on one intra-op thread for a module of tiny-tensor tests (threads only add
    overhead there, and stall under load). Modules opt in with
    ``pytestmark = pytest.mark.usefixtures("single_threaded_torch")``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
