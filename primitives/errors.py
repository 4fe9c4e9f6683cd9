"""The root of actsense's one exception family; primitives raise these, the CLI prints them."""

from __future__ import annotations


class ActsenseError(Exception):
    """An error with a message meant for the user (never shown with a traceback)."""


class MeshError(ActsenseError):
    """A mesh file that cannot be read, is empty or is not a triangle mesh."""


class WorkspaceError(ActsenseError):
    """A motion that would leave the declared workspace or go below the table."""
