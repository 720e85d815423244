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
    RUN/error.txt              a sweep job's failure, one line first (train.py)

:func:`run_status` reads from these whether a run is complete: the one rule
every tool that aggregates runs applies (coagents.plot, coagents.report,
coagents.sensitivity, coagents.stock_report and the sweep's own report).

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from coagents.checkpoint import CHECKPOINT_NAME, write_text_atomic
from coagents.errors import RunDirError

RUN_FILE = "run.json"
CONFIG_FILE = Path(".hydra") / "config.yaml"
ERROR_FILE = "error.txt"
#: where a resume moves the error.txt of the failure it recovers from (kept, not read)
RESOLVED_ERROR_FILE = "error.before_resume.txt"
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


def drop_keys(data: dict, keys) -> None:
    """Remove the dotted ``keys`` (``trainer.resume``; a whole node: ``logger``) from the
    plain config tree ``data``, in place, where present."""
    for key in keys:
        *parents, leaf = key.split(".")
        node = data
        for parent in parents:
            node = node.get(parent) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(leaf, None)


def config_hash(cfg: DictConfig | dict) -> str:
    """sha256 of the resolved config without the :data:`RESUMABLE` settings."""
    data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    data = json.loads(json.dumps(data))  # a deep copy of plain values
    drop_keys(data, RESUMABLE)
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


# -- is a run complete? --------------------------------------------------------------------
COMPLETE, STOPPED, DIVERGED, FAILED, UNFINISHED = (
    "complete",
    "stopped",
    "diverged",
    "failed",
    "unfinished",
)


@dataclass(frozen=True)
class RunStatus:
    """What a run directory holds: ``state`` (one of :data:`COMPLETE`, :data:`STOPPED`,
    :data:`DIVERGED`, :data:`FAILED`, :data:`UNFINISHED`) and, for any but a complete
    run, ``detail``: one line saying why."""

    state: str
    detail: str = ""

    @property
    def complete(self) -> bool:
        return self.state == COMPLETE

    def __str__(self) -> str:
        return self.state if not self.detail else f"{self.state} ({self.detail})"


def run_status(run_dir: str | Path) -> RunStatus:
    """Whether ``run_dir`` holds a complete run, and if not, why.

    - **failed** / **diverged**: an ``error.txt`` (a sweep job that failed; "diverged"
      when train.py's message says so), a ``summary.json`` that says the divergence
      guard stopped the run (a single run has no ``error.txt``), or a ``summary.json``
      that cannot be read;
    - **stopped**: ``summary.json`` says the run was stopped on request (Ctrl-C,
      SIGTERM, ``trainer.stop_after_episodes``): it can be resumed;
    - **unfinished**: no ``summary.json`` yet (the run is still going, or was killed),
      or a resume that extends the run to more episodes (``.hydra/config.yaml``) has not
      finished (``summary.json`` is of the shorter run);
    - **complete**: everything else with a ``summary.json``: every trial ran until it
      finished its episodes or was stopped by a cap or the failure rule (those are the
      run's result, counted by the reports).
    """
    run_dir = Path(run_dir)
    error = run_dir / ERROR_FILE
    if error.is_file():
        lines = error.read_text(errors="replace").strip().splitlines()
        first = lines[0] if lines else f"(empty {ERROR_FILE})"
        return RunStatus(DIVERGED if first.startswith("diverged") else FAILED, first)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        if (run_dir / "metrics.jsonl").is_file():
            return RunStatus(UNFINISHED, "no summary.json yet: still running, or killed")
        return RunStatus(UNFINISHED, "no summary.json and no metrics.jsonl")
    try:
        summary = read_data(summary_path, "json")
    except RunDirError as error:
        return RunStatus(FAILED, str(error))
    if not isinstance(summary, dict):
        return RunStatus(FAILED, f"{summary_path} is not a JSON object")
    if summary.get("stopped_by") == "divergence":
        return RunStatus(DIVERGED, f"diverged: {summary.get('error', 'summary.json says so')}")
    done, episodes = summary.get("episodes_done") or [], summary.get("episodes")
    if summary.get("interrupted"):
        reason = summary.get("stopped_by") or "a request"
        so_far = f"after {min(done)} of {episodes} episodes per trial; " if done else ""
        return RunStatus(STOPPED, f"stopped by {reason} {so_far}it can be resumed")
    target = _configured_episodes(run_dir)
    if isinstance(target, int) and isinstance(episodes, int) and target > episodes:
        return RunStatus(
            UNFINISHED,
            f"resumed to extend it to {target} episodes, not finished (summary.json is of "
            f"its first {episodes})",
        )
    return RunStatus(COMPLETE)


def _configured_episodes(run_dir: Path) -> object:
    """``trainer.episodes`` of the run's saved config (``None`` if it has none)."""
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        return None
    try:
        cfg = read_data(path, "yaml")
    except RunDirError:
        return None
    trainer = cfg.get("trainer") if isinstance(cfg, dict) else None
    return trainer.get("episodes") if isinstance(trainer, dict) else None
