"""The one exception family of actsense (every error it raises derives from `ActsenseError`),
as the engine sees it.

The root (`ActsenseError`) and the errors primitives raise (`MeshError`,
`WorkspaceError`) live in `actsense.primitives.errors`, because primitives never import
the engine; they are re-exported here next to the engine-only errors, so that
`except ActsenseError` in the CLI catches everything. `str(error)` is the user-facing
message; a traceback reaching the user is a bug.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterable

from actsense.primitives.errors import ActsenseError, MeshError, WorkspaceError

if TYPE_CHECKING:
    from actsense.engine.spec.diagnostics import Diagnostic

__all__ = ["ActsenseError", "SpecError", "MeshError", "BackendError", "WorkspaceError", "ConfigError"]


class SpecError(ActsenseError):
    """A task spec is wrong; `diagnostics` holds every problem found (errors and warnings)."""

    def __init__(self, diagnostics: Iterable[Diagnostic], message: str | None = None):
        self.diagnostics: list[Diagnostic] = list(diagnostics)
        if message is None:
            message = "\n".join(d.format() for d in self.diagnostics) or "invalid spec"
        super().__init__(message)
        self.message = message

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.severity == "error"]


class BackendError(ActsenseError):
    """The simulated or real robot backend failed or refused a command."""


class ConfigError(ActsenseError):
    """Bad configuration outside a task spec (CLI options, environment, settings)."""
