"""Registries: YAML names -> entries that build primitive objects, resolved when a file loads.

An :class:`Entry` (engine/build/entry.py) carries everything the engine needs to know about one
name: its settings (what the YAML may say under the name), its builder ``build(settings, ctx)
-> object``, the base class the object implements (checked after building) and an optional
``check`` hook that ``actsense validate`` calls to report a setting's problems at its line.

Each registry is filled from two sources, the same way: the built-ins' entries, declared one
module per kind in engine/build/builtins/, and third-party plugins, through the entry-point
groups ``actsense.selection``, ``actsense.inference``, ``actsense.actions``, ``actsense.models``
and ``actsense.events`` (each entry point names an :class:`Entry`, or a bare builder, which then
takes no settings). The spec's unions are made from the registries (``spec_model`` below), so a
plugin's name is valid in a task file, its settings are validated like a built-in's, and it
appears in ``actsense schema --with-plugins``. A plugin may not shadow a built-in name.

This module imports no primitive at import time (``actsense validate`` stays fast): builders
and base classes are imported when first used.
"""

from __future__ import annotations

import importlib
import re
from importlib.metadata import entry_points
from functools import lru_cache
from typing import Any

from pydantic import BaseModel

from actsense.primitives.errors import ActsenseError

from actsense.engine.build.builtins import actions, events, inference, models, selection
from actsense.engine.build.entry import Builder, BuildContext, CheckContext, Entry, Problem
from actsense.engine.spec import models as S

__all__ = ["BuildContext", "BuildError", "CheckContext", "Entry", "Problem", "Registry", "spec_model"]

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


class BuildError(ActsenseError):
    """A builder refused its settings: ``at`` is the YAML path of the choice (None: unknown)."""

    def __init__(self, at: tuple | None, message: str) -> None:
        super().__init__(message)
        self.at = at
        self.message = message


def _resolve(base: type | str | None) -> type | None:
    if base is None or isinstance(base, type):
        return base
    module, _, name = base.partition(":")
    return getattr(importlib.import_module(module), name)


class Registry:
    """The named entries of one primitive kind: built-ins first, then installed plugins.

    kind : a key of ``spec.models.CHOICE_KINDS`` (the entry-point group is ``actsense.KIND``);
    builtins : the kind's entries declared in engine/build/builtins/, in the order the spec's
    union lists them; base : the class every built object implements ("module:Class"; None: any)
    """

    def __init__(self, kind: str, builtins: dict[str, Entry], base: str | None) -> None:
        self.kind = kind
        self.what = S.CHOICE_KINDS[kind][0]
        self.base = base
        self._entries = dict(builtins)
        self._builtin = frozenset(builtins)
        self._plugins: dict[str, Entry] | None = None
        self.problems: list[str] = []  # why an installed plugin was refused (one line each)

    # ---------------------------------------------------------------- plugins

    def _load(self) -> None:
        if self._plugins is not None:
            return
        self._plugins = {}
        for ep in sorted(entry_points(group=f"actsense.{self.kind}"), key=lambda e: e.name):
            where = f"entry point actsense.{self.kind}:{ep.name} ({ep.value})"
            if ep.name in self._builtin:
                self.problems.append(f"{where}: '{ep.name}' is a built-in {self.what}; a plugin may not shadow it")
                continue
            if not _NAME.match(ep.name):
                self.problems.append(f"{where}: a name is lower case letters, digits and '_'")
                continue
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin must not break every other task
                self.problems.append(f"{where}: cannot import it ({type(exc).__name__}: {exc})")
                continue
            entry = obj if isinstance(obj, Entry) else Entry(obj) if callable(obj) else None
            if entry is None:
                self.problems.append(f"{where}: names neither an Entry nor a builder")
                continue
            if entry.settings is not None and not (
                isinstance(entry.settings, type) and issubclass(entry.settings, BaseModel)
            ):
                self.problems.append(f"{where}: its settings must be a pydantic model")
                continue
            self._plugins[ep.name] = Entry(entry.build, entry.settings, entry.base, entry.check, ep.value)

    def plugins(self) -> dict[str, Entry]:
        """Installed plugins of this kind, by name (loaded from entry points on first call)."""
        self._load()
        return dict(self._plugins)

    def register(self, name: str, entry: Entry | Builder) -> None:
        """Add a plugin in-process (as an entry point would); built-in names are refused."""
        if name in self._builtin:
            raise ValueError(f"'{name}' is a built-in {self.what}; a plugin may not shadow it")
        if not _NAME.match(name):
            raise ValueError(f"plugin name '{name}': lower case letters, digits and '_'")
        self._load()
        self._plugins[name] = entry if isinstance(entry, Entry) else Entry(entry)
        spec_model.cache_clear()

    # ---------------------------------------------------------------- lookup and build

    def names(self) -> list[str]:
        self._load()
        return sorted({**self._entries, **self._plugins})

    def ordered(self, with_plugins: bool = True) -> dict[str, Entry]:
        """Every entry in the order the spec's union lists it: built-ins as declared, then the
        installed plugins by name."""
        return {**self._entries, **(dict(sorted(self.plugins().items())) if with_plugins else {})}

    def entry(self, name: str) -> Entry:
        self._load()
        found = self._entries.get(name) or self._plugins.get(name)
        if found is None:
            raise KeyError(f"unknown {self.what} '{name}'; known: {', '.join(self.names())}")
        return found

    def is_plugin(self, name: str) -> bool:
        return name not in self._builtin and name in self.plugins()

    def build(self, name: str, settings: Any, ctx: BuildContext | None) -> Any:
        """Build ``name`` and check that the object implements the base class."""
        entry = self.entry(name)
        obj = entry.build(settings, ctx)
        base = _resolve(entry.base) or _resolve(self.base)
        if base is not None and not isinstance(obj, base):
            raise TypeError(
                f"{self.what} '{name}' ({entry.origin}) built a {type(obj).__name__}, not a {base.__name__}"
            )
        return obj


ACTION_SPACES = Registry("actions", actions.ENTRIES, actions.BASE)
INFERENCE = Registry("inference", inference.ENTRIES, inference.BASE)
SELECTORS = Registry("selection", selection.ENTRIES, selection.BASE)
MODELS = Registry("models", models.ENTRIES, models.BASE)
EVENT_REGISTRY = Registry("events", events.ENTRIES, None)
REGISTRIES: dict[str, Registry] = {r.kind: r for r in (ACTION_SPACES, INFERENCE, SELECTORS, MODELS, EVENT_REGISTRY)}


def plugin_problems() -> list[str]:
    """Every installed plugin refused, one line each (loads the entry points)."""
    out = []
    for r in REGISTRIES.values():
        r.plugins()
        out += r.problems
    return out


def installed_plugins() -> dict[str, dict[str, Entry]]:
    """kind -> name -> Entry of every installed plugin."""
    return {kind: r.plugins() for kind, r in REGISTRIES.items()}


@lru_cache(maxsize=None)
def spec_model(with_plugins: bool = True) -> type[S.TaskGraphSpec]:
    """The model task files are validated with: the TaskGraphSpec whose unions hold every
    registry's names, the installed plugins' too (loaded from their entry points first).
    Without plugins (or ``with_plugins=False``) it holds the built-ins only: the committed
    schema's model."""
    if with_plugins and not any(installed_plugins().values()):
        return spec_model(False)
    return S.task_spec(
        {kind: {n: e.settings for n, e in r.ordered(with_plugins).items()} for kind, r in REGISTRIES.items()}
    )
