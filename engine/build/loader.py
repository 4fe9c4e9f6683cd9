"""Two-pass loading: structure (pydantic) first, then meaning; every problem of both passes collected.

``check_file`` returns every diagnostic of a file (for ``actsense validate``); ``load_task``
raises SpecError on any error and returns the built TaskGraph otherwise. Nested graph files
are checked too, their problems reported against their own lines.

The structure pass validates with `spec_model()` (the built-in choices and the installed
plugins'); the graph is resolved once (engine/build/graph.py); the meaning pass (engine/build/checks.py),
the builder (engine/build/task.py) and the drawing (engine/tools/drawing.py) all read that one graph.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pydantic

from actsense.engine.build.checks import Checker
from actsense.engine.spec.diagnostics import Diagnostic, pydantic_errors_to_diagnostics, sort_diagnostics
from actsense.engine.errors import ActsenseError, SpecError
from actsense.engine.build.graph import ResolvedGraph, resolve_graph
from actsense.engine.build.registry import spec_model
from actsense.engine.spec.models import TaskGraphSpec
from actsense.engine.spec.yamlio import LoadedYaml, apply_overrides, load_yaml

if TYPE_CHECKING:
    from actsense.engine.build.task import TaskGraph

#: nested graph files (`graph: {file: ...}`) inside each other, at most this deep
MAX_GRAPH_FILE_DEPTH = 8
#: nested graph file references followed while checking one task file, counted each time a
#: file is used (a file used twice counts twice: the built graph holds it twice)
MAX_GRAPH_FILES = 32


class _FileBudget:
    """How many nested graph files one check has loaded (shared by the whole nesting)."""

    def __init__(self) -> None:
        self.loads = 0


def _structure(loaded: LoadedYaml) -> tuple[TaskGraphSpec | None, list[Diagnostic]]:
    if not isinstance(loaded.data, dict):
        return None, [Diagnostic(loaded.file, 1, 1, "error", "a task file holds a mapping (version, object, ...)")]
    model = spec_model()  # the built-in choices and the installed plugins'
    try:
        return model.model_validate(loaded.data), []
    except pydantic.ValidationError as exc:
        return None, pydantic_errors_to_diagnostics(exc, loaded.marks, loaded.file, model=model)


def check_file(
    path: str | Path,
    overrides: list[str] | None = None,
    stack: tuple[Path, ...] = (),
    _budget: _FileBudget | None = None,
) -> tuple[TaskGraphSpec | None, list[Diagnostic]]:
    """Every diagnostic of a task file (warnings too), sorted; the spec when it is valid.

    Raises ActsenseError (not SpecError) only when the file cannot be read at all.
    """
    spec, _, diags = check_graph_file(path, overrides, stack, _budget)
    return spec, diags


def check_graph_file(
    path: str | Path,
    overrides: list[str] | None = None,
    stack: tuple[Path, ...] = (),
    _budget: _FileBudget | None = None,
) -> tuple[TaskGraphSpec | None, ResolvedGraph | None, list[Diagnostic]]:
    """`check_file`, with the resolved graph (None when the structure is invalid): the graph
    that the builder and the drawing consume, so nested files are loaded once."""
    try:
        loaded = load_yaml(path)
    except SpecError as exc:
        return None, None, sort_diagnostics(exc.diagnostics)
    if overrides:
        apply_overrides(loaded.data, loaded.marks, overrides, loaded.warnings)
    spec, diags = _structure(loaded)
    diags = list(loaded.warnings) + diags
    graph = None
    if spec is not None:
        nested: list[Diagnostic] = []
        here = (*stack, Path(path).resolve())
        graph = resolve_graph(spec, path, _nested_loader(nested, here, _budget or _FileBudget()), stack)
        graph.marks = loaded.marks
        diags += nested + Checker(graph, loaded).run()
    has_error = any(d.severity == "error" for d in diags)
    return (None if has_error else spec), graph, sort_diagnostics(diags)


def _nested_loader(out: list[Diagnostic], stack: tuple[Path, ...], budget: _FileBudget):
    """load(path, name) for the resolver: check the nested file once (its diagnostics go to
    ``out``), within the depth and count limits. ``stack`` holds the files that include it;
    every use of a file counts against ``budget`` (the built graph holds it that many times)."""
    checked: dict[Path, TaskGraphSpec | None] = {}

    def load(path: Path, name: str):
        if len(stack) > MAX_GRAPH_FILE_DEPTH:
            return None, (
                f"nested graph files go more than {MAX_GRAPH_FILE_DEPTH} files deep "
                f"(each file's graph holding the next); not loading {name}"
            )
        if budget.loads >= MAX_GRAPH_FILES:
            return None, (
                f"more than {MAX_GRAPH_FILES} nested graph files in one task (a file "
                f"used twice counts twice); not loading {name}"
            )
        budget.loads += 1
        if path not in checked:
            try:
                checked[path], diags = check_file(path, stack=stack, _budget=budget)
            except ActsenseError as exc:
                return None, str(exc)
            out.extend(diags)
        return checked[path], ""

    return load


def load_graph(path: str | Path, overrides: list[str] | None = None) -> tuple[ResolvedGraph, list[Diagnostic]]:
    """The resolved graph of a valid task file and its warnings; SpecError otherwise."""
    spec, graph, diags = check_graph_file(path, overrides)
    if spec is None:
        raise SpecError([d for d in diags if d.severity == "error"] or diags)
    return graph, [d for d in diags if d.severity == "warning"]


def load_task(path: str | Path, overrides: list[str] | None = None) -> tuple[TaskGraph, list[Diagnostic]]:
    """A built TaskGraph and its warnings; SpecError listing every problem otherwise."""
    from actsense.engine.build.task import build_task

    from actsense.engine.build.registry import BuildError

    graph, warnings = load_graph(path, overrides)
    try:
        return build_task(graph.spec, path, graph=graph), warnings
    except BuildError as exc:  # at the line of the choice that refused
        if exc.at is None:
            raise ActsenseError(f"{path}: cannot build the task: {exc.message}") from None
        file, line, col = graph.marks.locate(exc.at, "key")
        raise SpecError([Diagnostic(file, line, col, "error", exc.message, exc.at)]) from None
    except ActsenseError:
        raise
    except (ValueError, KeyError, TypeError) as exc:  # a builder refused a combination the checks let through
        raise ActsenseError(f"{path}: cannot build the task: {exc}") from None
