"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from coagents import native


@pytest.fixture(params=["native", "eager"])
def both_kernels(request, monkeypatch):
    """Run a test twice: on the native kernels (where they build) and on the eager code.

    Modules opt in with ``pytestmark = pytest.mark.usefixtures("both_kernels")``;
    the eager run makes every population resolve ``kernel="auto"`` to its
    torch code, the path CUDA and float64 take.
    """
    if request.param == "eager":
        monkeypatch.setattr(native, "resolve", lambda *args, **kwargs: None)
    elif native.library() is None:
        pytest.skip("no C compiler: the native kernels are not built")
    return request.param
