"""The errors a user sees: what went wrong with their input, config or checkpoint, as one line.

Each is a ``ValueError`` whose message starts with what is at fault (the file, folder or config key);
the CLI prints it on one line (exit 2 for :class:`ConfigError`, 1 for the others). Imports nothing of the
package, so every layer can raise them. (A task plugin that cannot be loaded is
:class:`equiperceiver.tasks.TaskLoadError`.)
"""

from __future__ import annotations

from pathlib import Path


class DataError(ValueError):
    """Bad input data. ``path`` is the offending file or folder, ``problem`` says what is wrong."""

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{path}: {problem}")


class ConfigError(ValueError):
    """A config value or key is not what its dataclass declares; the message names the key path."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (missing, truncated, another model's weights); names the file."""
