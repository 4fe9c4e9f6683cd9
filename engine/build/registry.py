"""Registries: YAML names -> entries that build primitive objects, resolved when a file loads.

An :class:`Entry` carries everything the engine needs to know about one name: its settings
model (what the YAML may say under the name), its builder ``build(settings, ctx) -> object``,
the base class the object implements (checked after building) and an optional ``check`` hook
that ``actsense validate`` calls to report a setting's problems at its line.

Third-party primitives plug in through the entry-point groups ``actsense.selection``,
``actsense.inference``, ``actsense.actions``, ``actsense.models`` and ``actsense.events``; each
entry point names an :class:`Entry` (or a bare builder, which then takes no settings). They are
loaded before the spec's unions are built (``spec_model`` below), so a plugin's name
is valid in a task file, its settings are validated like a built-in's, and it appears in
``actsense schema --with-plugins``. A plugin may not shadow a built-in name.

This module imports no primitive at import time (``actsense validate`` stays fast): builders
and base classes are imported when first used.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from importlib.metadata import entry_points
from functools import lru_cache
from typing import Any, Callable, Iterable

from pydantic import BaseModel

from actsense.primitives.errors import ActsenseError

from actsense.engine.spec import models as S

Builder = Callable[[Any, "BuildContext"], Any]
KINDS = ("actions", "inference", "selection", "models", "events")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass
class BuildContext:
    """What builders may use: the probe, workspace, the subtask's object model and space."""

    probe: Any
    workspace: Any
    model: Any = None
    space: Any = None
    geometry: str = "exact"
    inference: Any = None  # the subtask's inference scheme, built before its selector
    target: Any = None  # (3,) object-frame target point
    tolerance: Any = None  # ToleranceSpec: the stop rule (radius, at_least), for progress Pi (Eq. 28)
    object: Any = None  # the task's object (the mesh itself, whatever model the subtask uses)


class BuildError(ActsenseError):
    """A builder refused its settings: ``at`` is the YAML path of the choice (None: unknown)."""

    def __init__(self, at: tuple | None, message: str) -> None:
        super().__init__(message)
        self.at = at
        self.message = message


@dataclass(frozen=True)
class CheckContext:
    """What a check hook sees: the validated spec around the setting (no mesh, no primitive).

    task : TaskGraphSpec; subtask : the SubtaskSpec (None for an event); space : its SpaceSpec
    (None when unknown); name : the qualified subtask name (or the arc's source for an event).
    """

    task: Any
    name: str
    subtask: Any = None
    space: Any = None


@dataclass(frozen=True)
class Problem:
    """One problem a check hook reports: ``field`` is a key (or a dotted path) inside the
    plugin's settings, or None for the setting as a whole."""

    message: str
    field: str | None = None
    severity: str = "error"


@dataclass(frozen=True)
class Entry:
    """One name of a registry.

    build    : builder(settings, ctx) -> object; ``settings`` is an instance of ``settings``
    settings : the pydantic model of the YAML under the name (None: the name takes no settings)
    base     : the class every built object must be an instance of ("module:Class" is imported
               on first use); None: the registry's own base
    check    : optional hook(settings, CheckContext) -> iterable of Problem or str; raising
               ValueError or TypeError reports the message at the setting
    """

    build: Builder
    settings: Any = None
    base: type | str | None = None
    check: Callable[[Any, CheckContext], Iterable[Problem | str] | None] | None = None
    origin: str = "built-in"  # "built-in" or the entry point ("pkg.module:ENTRY")


def _resolve(base: type | str | None) -> type | None:
    if base is None or isinstance(base, type):
        return base
    module, _, name = base.partition(":")
    return getattr(importlib.import_module(module), name)


def _settings_of(union: Any) -> dict[str, Any]:
    """name -> settings type of every member of a spec union (its one field's annotation)."""
    out = {}
    for model in S.choice_members(union):
        ((name, f),) = model.model_fields.items()
        out[name] = f.annotation
    return out


class Registry:
    """The named entries of one primitive kind: built-ins first, then installed plugins."""

    def __init__(self, kind: str, builders: dict[str, Builder], union: Any, base: str, what: str) -> None:
        self.kind = kind
        self.what = what
        self.base = base
        settings = _settings_of(union)
        if set(settings) != set(builders):
            raise AssertionError(f"{kind}: spec names {sorted(settings)} != builders {sorted(builders)}")
        self._entries = {n: Entry(b, settings[n]) for n, b in builders.items()}
        self._builtin = frozenset(builders)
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


# ---------------------------------------------------------------- built-in builders


def _face_touches(s, ctx: BuildContext):
    from actsense.primitives.actions import FaceTouches

    return FaceTouches(
        ctx.probe,
        ctx.workspace,
        ctx.model,
        faces=s.faces,
        standoff=s.standoff,
        overshoot=s.overshoot,
        sides_only=s.sides_only,
        reachable=s.reachable,
    )


def _zigzag(s, ctx: BuildContext):
    import numpy as np

    from actsense.primitives.actions import ZigzagSweeps, sweep_heights

    space, model, probe = ctx.space, ctx.model, ctx.probe
    lo, hi = [], []
    for axis in ("x", "y"):
        if axis in space.dofs:
            i = space.dofs.index(axis)
            lo.append(space.low[i])
            hi.append(space.high[i])
        else:
            lo.append(space.fixed[axis])
            hi.append(space.fixed[axis])
    radius = model.radius_xy
    heights, width = sweep_heights(ctx.object or model, probe.radius, s.height)
    # lines closer than the part's narrowest solid width at the sweep height (the probe's
    # diameter included) cannot pass it by, at any yaw
    spacing = 0.9 * width if s.spacing == "auto" else s.spacing
    return ZigzagSweeps(
        probe,
        ctx.workspace,
        np.array([lo, hi]),
        radius,
        spacing,
        heights,
        model.height,
        axis=s.axis,
        margin=s.margin,
        speed=s.speed,
    )


def _particle_filter(s, ctx: BuildContext):
    from actsense.primitives.inference import MeasurementModel, ParticleFilter

    mm = MeasurementModel(
        s.sigma_p, s.sigma_n, s.alpha_length, s.alpha_min, s.beta, s.normal_outlier, s.friction, s.normal_model
    )
    return ParticleFilter(
        ctx.model,
        ctx.probe.radius,
        mm,
        (s.sigma_contact, s.sigma_contact_angle),
        s.resample_threshold,
        s.roughening,
        s.recovery_sigmas,
        ctx.geometry,
        s.min_ess,
        s.max_stages,
        s.regularization,
    )


def _gain(s, ctx: BuildContext):
    """The expected gain on the subtask's own particle filter (same measurement model, kernel)."""
    from actsense.primitives.inference import ParticleFilter
    from actsense.primitives.information import InformationGain

    if not isinstance(ctx.inference, ParticleFilter):
        raise ValueError("information-driven selection needs a particle_filter inference scheme")
    return InformationGain.from_filter(ctx.inference, s.hypotheses, s.particles)


def _random(s, ctx: BuildContext):
    from actsense.primitives.selection import RandomSelector

    return RandomSelector()


def _sequential(s, ctx: BuildContext):
    from actsense.primitives.selection import SequentialSelector

    return SequentialSelector()


def _entropy_min(s, ctx: BuildContext):
    from actsense.primitives.selection import EntropyMinSelector

    return EntropyMinSelector(_gain(s, ctx), s.candidates)


def _act_reason(s, ctx: BuildContext):
    from actsense.primitives.selection import ActReasonSelector

    tol = ctx.tolerance
    return ActReasonSelector(
        _gain(s, ctx),
        s.t_alloc,
        s.candidates_max,
        s.n_full,
        s.t_eval_prior,
        s.t_prep_prior,
        s.max_doublings,
        target=ctx.target,
        radius=0.005 if tol is None else tol.radius,
        at_least=0.8 if tol is None else tol.at_least,
        objective=s.objective,
        stop=s.stop,
        min_evaluations=s.min_evaluations,
        refine=s.refine,
        refine_hypotheses=s.refine_hypotheses,
        screen=s.screen,
        screen_top=s.screen_top,
    )


def _derived(name: str) -> Builder:
    """An object model: the task's mesh (``ctx.object``) itself, or a shape derived from it."""

    def build(settings, ctx: BuildContext):
        from actsense.primitives.object_model import DERIVED_MODELS

        return ctx.object if name == "object" else DERIVED_MODELS[name](ctx.object)

    return build


def _event(name: str) -> Builder:
    def build(settings, ctx):
        from actsense.engine.build.events import EVENTS

        return EVENTS[name](settings)

    return build


ACTION_SPACES = Registry(
    "actions",
    {"face_touches": _face_touches, "zigzag": _zigzag},
    S.ActionChoice,
    "actsense.primitives.actions:ActionSpace",
    "action space",
)
INFERENCE = Registry(
    "inference",
    {"particle_filter": _particle_filter},
    S.InferenceChoice,
    "actsense.primitives.inference:InferenceScheme",
    "inference scheme",
)
SELECTORS = Registry(
    "selection",
    {"random": _random, "sequential": _sequential, "entropy_min": _entropy_min, "act_reason": _act_reason},
    S.SelectionChoice,
    "actsense.primitives.selection:ActionSelector",
    "action selection",
)
MODELS = Registry(
    "models",
    {n: _derived(n) for n in _settings_of(S.ModelChoice)},
    S.ModelChoice,
    "actsense.primitives.object_model:ObjectModel",
    "object model",
)
EVENT_REGISTRY = Registry("events", {n: _event(n) for n in _settings_of(S.EventChoice)}, S.EventChoice, None, "event")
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
    """The model task files are validated with: TaskGraphSpec, extended by the installed plugins
    (loaded from their entry points first). Without plugins (or ``with_plugins=False``) it is
    TaskGraphSpec itself, whose schema is the committed one."""
    if not with_plugins:
        return S.TaskGraphSpec
    plugins = {kind: {n: e.settings for n, e in entries.items()} for kind, entries in installed_plugins().items()}
    if not any(plugins.values()):
        return S.TaskGraphSpec
    return S.extended_spec(plugins)
