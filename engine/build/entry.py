"""What a primitive declares to be named in task files: its :class:`Entry`, and what its builder
and check hook receive (:class:`BuildContext`, :class:`CheckContext`) and report (:class:`Problem`).

Built-ins (engine/build/builtins/) and third-party plugins declare the same Entry; the
registries (engine/build/registry.py) are filled from both. This module imports nothing of the
engine's build layer, so that entries and registries can both import it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable


@dataclass(frozen=True)
class BuildContext:
    """What builders may use: the probe, workspace, the subtask's object model and space.

    Made whole for each build: the task's part first (probe, workspace, object, target,
    tolerance), then per subtask its space, model and kernel, and for the selector the subtask's
    inference scheme; an event's builder gets the task's part only.
    """

    probe: Any
    workspace: Any
    object: Any = None  # the task's object (the mesh itself, whatever model the subtask uses)
    target: Any = None  # (3,) object-frame target point
    tolerance: Any = None  # ToleranceSpec: the stop rule (radius, at_least), for progress Pi (Eq. 28)
    space: Any = None
    model: Any = None
    geometry: str = "exact"
    inference: Any = None  # the subtask's inference scheme, built before its selector


@dataclass(frozen=True)
class CheckContext:
    """What a check hook sees: the validated spec around the setting (no primitive is built).

    task : TaskGraphSpec; name : the qualified subtask name (or the arc's source for an event);
    subtask : the SubtaskSpec (None for an event); space : its SpaceSpec (None when unknown);
    sources : for an event, the specs of the subtasks its arc leaves (a ``*`` arc: all of them);
    spaces : the spaces visible in the graph (name -> SpaceSpec); terminals : the graph's
    terminal states; file : the task file; facts : the mesh's cached facts
    (engine/build/mesh_facts.py; None when the mesh cannot be read); carried : the DOFs the
    subtask's space leaves out whose estimate every `carry` arc into it brings along.
    """

    task: Any
    name: str
    subtask: Any = None
    space: Any = None
    sources: tuple = ()
    spaces: dict = field(default_factory=dict)
    terminals: tuple = ()
    file: Path | None = None
    facts: Any = None
    carried: frozenset = frozenset()


@dataclass(frozen=True)
class Problem:
    """One problem a check hook reports, placed at a YAML line:

    field : a key (or a dotted path) inside the settings, placed at its value; "" for settings
            that are one value (``{finished: localized}``), placed at that value; None: the
            setting as a whole, placed at the choice as written (``{name: ...}`` or the bare name)
    key   : True places it at the key that holds the choice (``actions:``) instead, for a problem
            with where the choice is used rather than with what it says
    """

    message: str
    field: str | None = None
    severity: str = "error"
    key: bool = False


Builder = Callable[[Any, BuildContext], Any]
Check = Callable[[Any, CheckContext], "Iterable[Problem | str] | None"]


@dataclass(frozen=True)
class Entry:
    """One name of a registry.

    build    : builder(settings, ctx) -> object; ``settings`` is an instance of ``settings``
    settings : the type of the YAML under the name: a pydantic model (a plugin's must be one),
               or for a built-in a plain type such as ``Annotated[int, Field(ge=1)]``; None: the
               name takes no settings
    base     : the class every built object must be an instance of ("module:Class" is imported
               on first use); None: the registry's own base
    check    : optional hook(settings, CheckContext) -> iterable of Problem or str; raising
               ValueError or TypeError reports the message at the setting
    """

    build: Builder
    settings: Any = None
    base: type | str | None = None
    check: Check | None = None
    origin: str = "built-in"  # "built-in" or the entry point ("pkg.module:ENTRY")
