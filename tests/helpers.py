"""Shared test helpers: building lone nodes, slicing replicas out of state, running train.py."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from coagents import native
from coagents.node import BuildContext, OutputSpec

ROOT = Path(__file__).resolve().parents[1]

#: build_node returns populations on their kernels (``native.fuse``): set by the
#: ``both_kernels`` fixture (tests/conftest.py) for its native run
FUSE = False


def build_node(
    node,
    in_features: int | list[OutputSpec],
    batch_size: int = 1,
    seed: int = 0,
    name: str = "node",
):
    """Build ``node`` for ``batch_size`` replicas reading ``in_features`` real inputs.

    Under the ``both_kernels`` fixture's native run, a population with a
    kernel comes back on it (:func:`coagents.native.fuse`: the node's own
    calls, run by its C op), so the same test checks both paths.
    """
    if isinstance(in_features, int):
        inputs = [OutputSpec((in_features,))] if in_features else []
    else:
        inputs = in_features
    ctx = BuildContext(
        batch_size, torch.device("cpu"), torch.float32, torch.Generator().manual_seed(seed), name
    )
    node.build(inputs, ctx)
    return native.fuse(node) if FUSE else node


def replica_state(module: torch.nn.Module, b: int) -> dict:
    """The state of replica ``b`` (every tensor sliced at ``b:b+1`` on its batch axis)."""
    out = {}
    for key, value in module.state_dict().items():
        if isinstance(value, torch.Tensor) and value.dim() > 0:
            out[key] = value[b : b + 1].clone()
        else:
            out[key] = value
    return out


def load_replica(target: torch.nn.Module, source: torch.nn.Module, b: int) -> None:
    """Copy replica ``b`` of ``source`` into the single-replica ``target``."""
    target.load_state_dict(replica_state(source, b))


def train(
    *overrides: str,
    check: bool = True,
    timeout: int = 600,
    cwd: str | Path | None = None,
    env: dict | None = None,
) -> subprocess.CompletedProcess:
    """Run ``python train.py *overrides`` in a subprocess; raise with its output if it fails.

    It runs in ``cwd`` (default: a new temporary directory, removed afterwards),
    so a run without ``hydra.run.dir`` never writes into the repository's
    ``outputs/``. ``env`` adds environment variables.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "0", **(env or {})}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    with tempfile.TemporaryDirectory(prefix="train-cwd-") as scratch:
        result = subprocess.run(
            [sys.executable, str(ROOT / "train.py"), *overrides],
            cwd=cwd or scratch,
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
        )
    if check and result.returncode != 0:
        raise AssertionError(f"train.py failed:\n{result.stdout}\n{result.stderr}")
    return result


class TouchPayload:
    """Unpickled with ``weights_only=False``, this runs ``touch marker``: a load that runs
    code from a file leaves the marker behind."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


#: metrics tables that are not one (content, what the refusal says): the plot and the report
DAMAGED_TABLES = [
    ("garbage\n", "line 1: not a metrics row"),
    ('{"trial": 0, "episode": 0, "steps": 5}\n\0\0\0\n', "line 2: not a metrics row"),
    ('{"steps": 5}\n', "row 1: trial = None, not an index from 0"),
]
