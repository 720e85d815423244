"""Take one trial's learned policy out of a run, save it, and load it back to run elsewhere.

    python -m coagents.export RUN_DIR --trial I --out policy.pt

rebuilds the run's learner from its saved config (validated, only allowed
targets: :mod:`coagents.safe_instantiate`), loads its checkpoint (checksum
and run identity checked: :mod:`coagents.checkpoint`), takes trial ``I`` out
as a one-trial learner and saves it. In Python::

    from coagents.export import load_policy
    policy = load_policy("policy.pt")      # a one-trial learner, in greedy mode (eval())
    action = policy.act(obs[None])         # obs of one env; batch of 1

The file is loaded with ``torch.load(weights_only=True)`` and the learner is
rebuilt from the config stored in it through the same allow-list, so loading
a policy someone sends runs no code. It holds (format ``coagents-policy``,
version 1): the learner's resolved config, the observation and action spaces
(as plain values), the one-trial ``state_dict``, where it came from (run id,
config hash, trial, step) and a checksum of all of it.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from omegaconf import OmegaConf

from coagents.checkpoint import check_identity as check_checkpoint_identity
from coagents.checkpoint import checksum, not_loadable, read_checkpoint, write_bytes_atomic
from coagents.errors import CheckpointError, ConfigError, RunDirError
from coagents.safe_instantiate import AllowList, safe_instantiate

FORMAT, VERSION = "coagents-policy", 1


# -- spaces as plain values -----------------------------------------------------------------
def space_to_dict(space: spaces.Space) -> dict[str, Any]:
    """A Gymnasium space as tensors and plain values (loadable with ``weights_only=True``)."""
    if isinstance(space, spaces.Box):
        return {
            "kind": "Box",
            "low": torch.as_tensor(space.low),
            "high": torch.as_tensor(space.high),
            "dtype": str(np.dtype(space.dtype)),
        }
    if isinstance(space, spaces.Discrete):
        return {"kind": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiBinary):
        return {"kind": "MultiBinary", "n": np.asarray(space.n).tolist()}
    if isinstance(space, spaces.MultiDiscrete):
        return {
            "kind": "MultiDiscrete",
            "nvec": torch.as_tensor(space.nvec),
            "start": torch.as_tensor(space.start),
        }
    raise TypeError(f"cannot save a {type(space).__name__} space (Box, Discrete, MultiBinary, ...)")


def space_from_dict(data: dict[str, Any]) -> spaces.Space:
    kind = data.get("kind")
    if kind == "Box":
        dtype = np.dtype(data["dtype"])
        return spaces.Box(data["low"].numpy(), data["high"].numpy(), dtype=dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]), start=int(data["start"]))
    if kind == "MultiBinary":
        return spaces.MultiBinary(data["n"])
    if kind == "MultiDiscrete":
        start = data.get("start")  # (files of before it was saved: 0)
        return spaces.MultiDiscrete(
            data["nvec"].numpy(), start=None if start is None else start.numpy()
        )
    raise ValueError(f"unknown space kind {kind!r}")


# -- taking a trial out -----------------------------------------------------------------------
def _slice_state(state: dict[str, Any], single: dict[str, Any], index: int) -> dict[str, Any]:
    """``state`` (a batched learner's) for a one-trial learner whose own state is ``single``:
    a tensor that is ``[1, ...]`` there and ``[B, ...]`` here is cut to row ``index``;
    any other is the trials' shared value, taken whole (one whose first size only happens
    to equal ``B``, such as a generator's state, is not a batch dimension)."""
    out = {}
    for key, value in state.items():
        mine = single.get(key)
        if (
            isinstance(value, torch.Tensor)
            and isinstance(mine, torch.Tensor)
            and value.dim() > 0
            and mine.shape[:1] == (1,)
            and value.shape[1:] == mine.shape[1:]
        ):
            out[key] = value[index : index + 1].clone()
        elif isinstance(value, dict) and isinstance(mine, dict):
            out[key] = _slice_state(value, mine, index)
        else:
            out[key] = value
    return out


def one_trial(learner, index: int, build_single) -> Any:
    """Trial ``index`` of a set-up learner as a one-trial learner.

    Uses the learner's own ``trial(i)`` where it has one (the network's
    exact extraction); otherwise a one-trial learner from ``build_single()``
    gets every batched tensor's row ``index``.
    """
    if hasattr(learner, "trial"):
        return learner.trial(index)
    single = build_single()
    single.load_state_dict(_slice_state(learner.state_dict(), single.state_dict(), index))
    return single


def export_trial(
    run_dir: str | Path, trial: int, out: str | Path, allow: AllowList | None = None
) -> Path:
    """Save trial ``trial`` of the run in ``run_dir`` to ``out``; returns ``out``.

    Raises:
        ConfigError, CheckpointError, RunDirError: one line, naming the file or key.
    """
    from coagents.config import learner_key, validate
    from coagents.experiment import build_env, build_learner
    from coagents.resume import load_saved_config
    from coagents.run_dir import read_identity, saved_config_hash

    run_dir = Path(run_dir)
    if not (run_dir / ".hydra" / "config.yaml").is_file():
        raise RunDirError(_not_a_run(run_dir))
    cfg = load_saved_config(run_dir)
    cfg.trainer.resume = None
    validate(cfg, allow)
    identity = read_identity(run_dir)
    if saved_config_hash(run_dir) != identity["config_hash"]:
        raise ConfigError(f"{run_dir}/.hydra/config.yaml differs from the config the run started")
    trials = int(cfg.trainer.trials)
    if not 0 <= trial < trials:
        raise ConfigError(f"--trial {trial}: the run has trials 0..{trials - 1}")
    payload = read_checkpoint(run_dir, "cpu")
    check_checkpoint_identity(payload["identity"], identity, run_dir / "checkpoint.pt")
    state = payload["state"]
    cfg.device = "cpu"
    single_cfg = cfg.copy()
    single_cfg.trainer.trials = 1
    env = build_env(single_cfg)
    try:
        learner = build_learner(cfg, env, allow)
        learner.load_state_dict(state["learner"])
        policy = one_trial(learner, trial, lambda: build_learner(single_cfg, env, allow))
        obs_space, act_space = env.single_observation_space, env.single_action_space
    finally:
        env.close()
    key = learner_key(cfg)
    body = {
        "learner_key": key,
        "learner_config": OmegaConf.to_container(cfg[key], resolve=True),
        "observation_space": space_to_dict(obs_space),
        "action_space": space_to_dict(act_space),
        "state": policy.state_dict(),
        "source": {
            "run_dir": str(run_dir.resolve()),
            **identity,
            "trial": trial,
            "step": int(state["trainer"]["step"]),
            "env_id": str(cfg.env.id),
        },
    }
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, "checksum": checksum(body), **body}, buffer)
    return write_bytes_atomic(buffer.getbuffer(), out)


def _not_a_run(path: Path) -> str:
    """Why ``path`` cannot be exported: missing, a multirun directory, or no run at all."""
    if not path.is_dir():
        return f"{path}: no such run directory"
    jobs = sorted(p.parent.parent for p in path.glob("*/.hydra/config.yaml"))
    if jobs:
        return (
            f"{path} is not a run but holds {len(jobs)} (a multirun directory?): export one of "
            f"them, e.g. {jobs[0]}"
        )
    return f"{path} is not a run directory (no .hydra/config.yaml; train.py's output is one)"


def load_policy(path: str | Path, device: str = "cpu", allow: AllowList | None = None):
    """The one-trial learner saved by :func:`export_trial`, set up and in greedy mode.

    Loaded with ``weights_only=True``; the learner is rebuilt from the file's
    config only from allowed targets (``allow``: beyond the project's own).

    Raises:
        CheckpointError: the file is not a policy, or damaged.
        ConfigError: its config names a target that is not allowed.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    try:
        data = torch.load(path, map_location=device, weights_only=True)
    except Exception as error:
        raise CheckpointError(not_loadable(path, error, "policy file")) from None
    if not (isinstance(data, dict) and data.get("format") == FORMAT):
        raise CheckpointError(f"{path} is not a coagents policy file (format {FORMAT!r})")
    if data.get("version") != VERSION:
        raise CheckpointError(f"{path}: policy format version {data.get('version')!r} unknown")
    body = {k: v for k, v in data.items() if k not in ("format", "version", "checksum")}
    if checksum(body) != data.get("checksum"):
        raise CheckpointError(f"{path} is damaged: its contents do not match their checksum")
    recipe = safe_instantiate(data["learner_config"], data["learner_key"], allow, _convert_="all")
    learner = recipe.setup(
        space_from_dict(data["observation_space"]),
        space_from_dict(data["action_space"]),
        batch_size=1,
        seed=0,
        device=device,
    )
    learner.load_state_dict(data["state"])
    learner.eval()
    return learner


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(
        prog="python -m coagents.export", description="Save one trial of a run as a policy file."
    )
    parser.add_argument("run_dir", type=Path, help="the run directory (train.py's output)")
    parser.add_argument("--trial", type=int, default=0, help="which trial (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="the policy file to write")
    parser.add_argument(
        "--allow",
        action="append",
        default=[],
        help="an extra target the run's config may build (my_pkg.MyUnit or my_pkg.*)",
    )
    args = parser.parse_args(argv)
    try:
        out = export_trial(args.run_dir, args.trial, args.out, AllowList.from_sources(args.allow))
    except (ConfigError, CheckpointError, RunDirError, FileNotFoundError) as error:
        print(f"[export] {' '.join(str(error).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as error:
        print(f"[export] cannot write {error.filename}: {error.strerror}", file=sys.stderr)
        raise SystemExit(4) from None
    print(f"[export] trial {args.trial} of {args.run_dir} -> {out}")
    return out


if __name__ == "__main__":
    from coagents.cli import run_command

    run_command(main)
