"""Resuming a run: its saved config, the overrides a resume accepts, the checks before it starts.

``python train.py trainer.resume=RUN`` runs ``RUN/.hydra/config.yaml``, the
resolved config the run started with, treated like any config: merged onto
the schema, validated, and built only from allowed targets
(:mod:`coagents.safe_instantiate`; the allow-list comes from the resume's own
command line and environment, never from the saved file). A resume accepts
only the overrides of :data:`~coagents.run_dir.RESUMABLE`:

- ``trainer.episodes``: at least the saved count (it extends the run);
- ``trainer.stop_after_episodes``: applies to this call only (default: none);
- ``trainer.checkpoint_every``, ``logger.progress``, ``allow_targets``.

Any other override would be ignored, so it is refused, naming its key. A
changed ``trainer.episodes`` or ``trainer.checkpoint_every`` is written back
to the saved config (after every check), so the next resume keeps it.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from coagents.config import Config
from coagents.errors import ConfigError, RunDirError
from coagents.run_dir import CONFIG_FILE, RESUMABLE

#: characters a shell takes literally inside double quotes (the rest need single quotes)
_SHELL_SPECIAL = re.compile(r'["$`\\!]')


def hydra_quote(value: str) -> str:
    """``value`` as a Hydra override value that parses back to exactly ``value``.

    A path holding ``=``, ``,``, a quote, brackets or a leading ``~`` does not
    parse bare (a sweep job's directory always holds ``=``), so it is
    single-quoted: a quote is escaped, and so is each backslash of a run that
    ends at a quote or at the closing quote (Hydra reads the others
    literally). A value that parses bare as the same string stays bare. (A
    ``${`` stays an interpolation even quoted: :func:`typed_path` refuses it.)
    """
    if _parses_bare(value):
        return value
    escaped = re.sub(
        r"(\\*)('|\Z)", lambda m: m.group(1) * 2 + ("\\'" if m.group(2) else ""), value
    )
    return f"'{escaped}'"


def _hydra_string(text: str) -> str | None:
    """The string Hydra parses from the override value ``text`` (``None``: not a string,
    or not Hydra's grammar)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_override(f"key={text}").value()
    except Exception:  # Hydra's grammar errors
        return None
    return parsed if isinstance(parsed, str) else None


def _parses_bare(value: str) -> bool:
    return _hydra_string(value) == value


def shell_quote(word: str) -> str:
    """``word`` for a POSIX shell: bare if safe, else double quotes if they keep it, else ``'``."""
    if word and shlex.quote(word) == word:
        return word
    if not _SHELL_SPECIAL.search(word):
        return f'"{word}"'
    return shlex.quote(word)


def resume_command(run_dir: str | Path) -> str:
    """The command that resumes ``run_dir``, as it runs when pasted into a shell (any path)."""
    return "python train.py " + shell_quote(f"trainer.resume={hydra_quote(str(run_dir))}")


def typed_path(text: str) -> str:
    """The path an override's value ``text`` names, however it was quoted.

    ``text`` itself where such a file or directory exists (the shell took the
    quotes away, as in the loop ``trainer.resume="$d"`` over a sweep's jobs,
    whose names hold ``=`` and ``,``); else the string Hydra parses from it
    (``trainer.resume='a=b'``, quoted for Hydra); else ``text``.
    """
    if not text or Path(text).exists():
        return text
    parsed = _hydra_string(text)
    return text if parsed is None else parsed


def override_keys(overrides: list[str]) -> list[str]:
    """The keys (or config groups) Hydra override strings set: ``+trainer.k=1`` -> ``trainer.k``."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return [override.key_or_group for override in parsed]


def load_saved_config(run_dir: str | Path) -> DictConfig:
    """``RUN/.hydra/config.yaml`` merged onto the schema; it must be fully resolved.

    Raises:
        RunDirError: the file is missing or not a YAML mapping.
        ConfigError: it holds an interpolation, an unknown key or a wrong type.
    """
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise RunDirError(
            f"{path} is missing: the run's saved config is gone, so it cannot be resumed"
        )
    try:
        saved = OmegaConf.load(path)
    except Exception as error:  # yaml errors
        message = " ".join(str(error).split())
        raise RunDirError(f"{path} is not a readable YAML config ({message})") from None
    if not isinstance(saved, DictConfig):
        raise RunDirError(f"{path} is not a YAML mapping of settings")
    _refuse_interpolations(OmegaConf.to_container(saved, resolve=False), path, "")
    try:
        return OmegaConf.merge(OmegaConf.structured(Config), saved)
    except OmegaConfBaseException as error:
        key = getattr(error, "full_key", None) or "?"
        message = str(error).splitlines()[0]
        raise ConfigError(f"{path}: {key}: {message}") from None


def _refuse_interpolations(node, path: Path, key: str) -> None:
    """A saved config is written resolved; an interpolation in it was put there by hand."""
    if isinstance(node, dict):
        for child_key, child in node.items():
            _refuse_interpolations(child, path, f"{key}.{child_key}" if key else str(child_key))
    elif isinstance(node, list):
        for index, child in enumerate(node):
            _refuse_interpolations(child, path, f"{key}[{index}]")
    elif isinstance(node, str) and "${" in node:
        raise ConfigError(
            f"{path}: {key} holds an interpolation ({node!r}); train.py saves configs fully "
            "resolved, and a saved config may not read other values or the environment"
        )


_ABSENT = object()


def _same_as_saved(key: str, composed: DictConfig, saved: DictConfig) -> bool:
    """Whether the override of ``key`` gives the value the run saved (the command that
    started the run, with ``trainer.resume=`` added, changes nothing: it is accepted)."""
    mine = OmegaConf.select(composed, key, default=_ABSENT)
    theirs = OmegaConf.select(saved, key, default=_ABSENT)
    if mine is _ABSENT or theirs is _ABSENT:
        return False

    def plain(value):
        return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value

    return plain(mine) == plain(theirs)


def resumed_config(
    run_dir: str | Path, composed: DictConfig, overrides: list[str]
) -> tuple[DictConfig, bool, bool]:
    """The saved config of ``run_dir`` with this call's accepted overrides applied.

    Args:
        run_dir: the run being resumed (``trainer.resume``).
        composed: this call's composed config (where the overrides' values come from).
        overrides: this call's command-line overrides (Hydra's ``overrides.task``).

    Returns:
        ``(config, changed, extended)``: ``changed`` when the saved config must
        be rewritten (more episodes, another checkpoint interval); ``extended``
        when ``trainer.episodes`` grew.

    Raises:
        ConfigError: naming an override a resume would ignore (one that gives the saved
            value changes nothing and is accepted), or fewer episodes.
    """
    cfg = load_saved_config(run_dir)
    given = override_keys(overrides)
    for key in given:
        if key not in RESUMABLE and not _same_as_saved(key, composed, cfg):
            raise ConfigError(
                f"{key}: a resume runs the saved config of {run_dir} and would ignore this "
                f"override; it accepts only {', '.join(RESUMABLE)} (trainer.episodes to "
                "extend the run), and overrides that give the saved values; start a new run "
                "to change anything else"
            )
    saved_episodes = int(cfg.trainer.episodes)
    changed = False
    cfg.trainer.resume = composed.trainer.resume
    cfg.trainer.stop_after_episodes = (
        composed.trainer.stop_after_episodes if "trainer.stop_after_episodes" in given else None
    )
    cfg.allow_targets = list(composed.allow_targets) if "allow_targets" in given else []
    if "trainer.episodes" in given:
        episodes = int(composed.trainer.episodes)
        if episodes < saved_episodes:
            raise ConfigError(
                f"trainer.episodes={episodes} is below the {saved_episodes} episodes of the run "
                f"in {run_dir}; a resume can only extend a run"
            )
        changed |= episodes != saved_episodes
        cfg.trainer.episodes = episodes
    if "trainer.checkpoint_every" in given:
        changed |= composed.trainer.checkpoint_every != cfg.trainer.checkpoint_every
        cfg.trainer.checkpoint_every = composed.trainer.checkpoint_every
    if "logger.progress" in given:
        cfg.logger.progress = composed.logger.progress
    return cfg, changed, int(cfg.trainer.episodes) > saved_episodes
