"""A run directory's own files: its saved config, its identity, and tidying up after errors.

``train.py`` writes these itself, after the config has passed every check
(Hydra's own ``.hydra/`` output is switched off with ``hydra.output_subdir:
null``), so a config error leaves nothing behind and a resume overwrites
nothing before reading it::

    RUN/.hydra/config.yaml     the run's config, fully resolved (what a resume runs)
    RUN/.hydra/hydra.yaml      Hydra's settings for the job (for reference)
    RUN/.hydra/overrides.yaml  the command line's overrides (for sweep tables)
    RUN/run.json               {"run_id", "config_hash", "created"}: the run's identity
    RUN/train.log              what the run printed (coagents.console_log)

The identity ties the checkpoint to its run: every checkpoint stores it and a
resume refuses one that differs (:mod:`coagents.checkpoint`). The config hash
covers the whole resolved config except the settings a resume may change
(:data:`RESUMABLE`), so a run extended with more episodes keeps its identity
while a checkpoint written under another seed or step size does not match.
"""

from __future__ import annotations

import hashlib
import json
import time
import uuid
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from coagents.checkpoint import CHECKPOINT_NAME, write_text_atomic
from coagents.errors import RunDirError

RUN_FILE = "run.json"
CONFIG_FILE = Path(".hydra") / "config.yaml"
#: settings a resume may change (coagents.resume); everything else is the run's identity
RESUMABLE = (
    "trainer.resume",
    "trainer.episodes",
    "trainer.stop_after_episodes",
    "trainer.checkpoint_every",
    "logger.progress",
    "allow_targets",
)
#: files whose presence means a directory holds a run
RUN_MARKERS = (CHECKPOINT_NAME, "metrics.jsonl", "summary.json", RUN_FILE, str(CONFIG_FILE))


def config_hash(cfg: DictConfig | dict) -> str:
    """sha256 of the resolved config without the :data:`RESUMABLE` settings."""
    data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    data = json.loads(json.dumps(data))  # a deep copy of plain values
    for key in RESUMABLE:
        *parents, leaf = key.split(".")
        node = data
        for parent in parents:
            node = node.get(parent, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(leaf, None)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def saved_config_hash(run_dir: str | Path) -> str:
    """:func:`config_hash` of ``RUN/.hydra/config.yaml`` as saved: what ``run.json`` recorded
    when the run started (the file holds the resolved config it hashed).

    Taken from the file, not from the config a resume builds (the file merged onto
    today's schema): a setting added to the schema since the run started is not in
    the file, and takes its default, which keeps the behaviour the run had
    (:class:`coagents.config.Config` says so for every new setting).
    """
    return config_hash(OmegaConf.to_container(OmegaConf.load(Path(run_dir) / CONFIG_FILE)))


def write_resumed_config(run_dir: str | Path, cfg: DictConfig) -> Path:
    """Rewrite ``RUN/.hydra/config.yaml`` with the :data:`RESUMABLE` settings of ``cfg``
    (a resume that extends the run), every other line as the run saved it: settings the
    schema gained since stay out of the file, so its hash stays the run's."""
    path = Path(run_dir) / CONFIG_FILE
    saved = OmegaConf.load(path)
    for key in RESUMABLE:
        value = OmegaConf.select(cfg, key, default=None)
        if value is not None or OmegaConf.select(saved, key, default=None) is not None:
            OmegaConf.update(saved, key, value, merge=False, force_add=True)
    return write_text_atomic(OmegaConf.to_yaml(saved), path)


def new_identity(cfg: DictConfig) -> dict[str, str]:
    return {"run_id": uuid.uuid4().hex, "config_hash": config_hash(cfg)}


def holds_run(run_dir: str | Path) -> str | None:
    """The first file showing that ``run_dir`` holds a run, or ``None``."""
    run_dir = Path(run_dir)
    for name in RUN_MARKERS:
        if (run_dir / name).exists():
            return name
    return None


def write_config(run_dir: str | Path, cfg: DictConfig) -> Path:
    """Write the resolved config to ``RUN/.hydra/config.yaml`` (atomically)."""
    text = OmegaConf.to_yaml(OmegaConf.create(OmegaConf.to_container(cfg, resolve=True)))
    return write_text_atomic(text, Path(run_dir) / CONFIG_FILE)


def write_run_files(
    run_dir: str | Path,
    cfg: DictConfig,
    identity: dict[str, str],
    hydra_cfg: Any = None,
    overrides: list[str] | None = None,
) -> None:
    """Write ``.hydra/`` and ``run.json`` of a new run (after every check has passed)."""
    run_dir = Path(run_dir)
    if hydra_cfg is not None:
        node = OmegaConf.create({"hydra": OmegaConf.to_container(hydra_cfg, resolve=False)})
        write_text_atomic(OmegaConf.to_yaml(node), run_dir / ".hydra" / "hydra.yaml")
    if overrides is not None:
        text = OmegaConf.to_yaml(OmegaConf.create(list(overrides)))
        write_text_atomic(text, run_dir / ".hydra" / "overrides.yaml")
    write_config(run_dir, cfg)
    record = {**identity, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_text_atomic(json.dumps(record, indent=2) + "\n", run_dir / RUN_FILE)


def read_identity(run_dir: str | Path) -> dict[str, str]:
    """The ``run_id`` and ``config_hash`` recorded in ``RUN/run.json``.

    Raises:
        RunDirError: the file is missing or not what train.py writes.
    """
    path = Path(run_dir) / RUN_FILE
    if not path.is_file():
        raise RunDirError(
            f"{path} is missing: the run has no identity to check its checkpoint against "
            "(it was written by an older coagents, or not by train.py); it cannot be resumed"
        )
    try:
        record = json.loads(path.read_text())
        return {"run_id": str(record["run_id"]), "config_hash": str(record["config_hash"])}
    except (ValueError, KeyError, TypeError) as error:
        raise RunDirError(f"{path} is damaged ({error}); the run cannot be resumed") from None


def nearest_existing(path: str | Path) -> Path:
    """``path`` itself if it exists, else its closest existing parent."""
    path = Path(path).resolve()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def remove_empty(run_dir: str | Path, existed: str | Path) -> None:
    """Remove ``run_dir`` and its parents while they are empty, strictly below ``existed``.

    ``existed`` is :func:`nearest_existing` of the run directory before Hydra
    created it, so after a config error this takes away exactly the folders
    made for the run (the run directory, a new dated folder above it) and
    nothing that existed before or holds a file.
    """
    existed = Path(existed).resolve()
    path = Path(run_dir).resolve()
    while path != existed and existed in path.parents:
        try:
            path.rmdir()  # fails unless empty
        except OSError:
            return
        path = path.parent


def read_data(path: str | Path, kind: str = "auto"):
    """A run directory's JSON or YAML file (``kind``: ``json``, ``yaml``, ``omegaconf``,
    or ``auto`` from the suffix), read as data only (safe YAML: a ``!!python`` tag is an
    error, nothing runs).

    Raises:
        RunDirError: the file cannot be read or parsed, naming it (one line).
    """
    import yaml

    path = Path(path)
    if kind == "auto":
        kind = "json" if path.suffix == ".json" else "yaml"
    try:
        if kind == "omegaconf":
            return OmegaConf.load(path)
        text = path.read_text(encoding="utf-8")
        return json.loads(text) if kind == "json" else yaml.safe_load(text)
    except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError) as error:
        message = " ".join(str(error).split())
        what = "JSON" if kind == "json" else "YAML"
        raise RunDirError(f"{path} is not a readable {what} file ({message})") from None
