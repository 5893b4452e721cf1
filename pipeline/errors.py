"""Errors a user can act on; the CLI maps each to an exit code and prints its one-line message."""

from __future__ import annotations


class DevfabError(Exception):
    """Base class: ``str(err)`` is one sentence naming what, where and how to fix it."""

    exit_code = 1


class ConfigError(DevfabError):
    """Bad config file, config key or command-line argument (exit code 2)."""

    exit_code = 2


class MeshInputError(DevfabError):
    """Input mesh missing, unreadable or unusable (exit code 3)."""

    exit_code = 3


class DegenerateMeshError(DevfabError):
    """A mesh handed to a geometry routine is degenerate (zero-area faces, unreferenced vertices)."""

    exit_code = 3


class StageResultError(DevfabError):
    """A stage cannot deliver what its config demands on this input (e.g. a flattened piece that no
    split brings within ``flatten.stretch_limit``); the message names the part and the setting to change
    (exit code 5)."""

    exit_code = 5
