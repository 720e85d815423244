"""The errors a run reports as one line (``train.py`` prints them without a traceback).

Each message names the config key, argument or file at fault and what was
expected, so the user can act on it without reading code:

- :class:`ConfigError`: a config value that cannot work (also a refused
  ``_target_``, an unknown override on resume);
- :class:`CheckpointError`: a checkpoint that is missing, damaged, from
  another run or does not fit the network built from the run's config;
- :class:`RunDirError`: a run directory that cannot be used as asked (it
  already holds a run, a file of it is missing or unwritable).

All three are ``ValueError`` subclasses, so library callers that already catch
``ValueError`` for bad arguments keep working.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A config value that cannot work; the message names the full key."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed; the message names the file and why."""


class RunDirError(ValueError):
    """A run directory that cannot be used as asked; the message names the path."""
