"""Build runtime objects from a validated spec, once (STYLE 1: spec, runtime, tools apart).

Nested graphs are flattened into qualified names ("FINE.A"): the statechart nests them, the
run loop looks subtasks up by the qualified name of the current leaf state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from actsense.primitives.actions import ActionSpace, Probe, Workspace
from actsense.primitives.inference import InferenceScheme
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.selection import ActionSelector
from actsense.primitives.spaces import DEFAULT_RESOLUTION, ConfigurationSpace

from actsense.engine.build.events import Predicate
from actsense.engine.build.graph import SEP, Level, ResolvedGraph, resolve_graph
from actsense.engine.build.mesh_facts import load_object, rest_index
from actsense.engine.build.registry import ACTION_SPACES, EVENT_REGISTRY, INFERENCE, MODELS, SELECTORS, BuildContext, BuildError
from actsense.engine.spec.models import EventChoice, NestedSubtaskSpec, SubtaskSpec, TaskGraphSpec


@dataclass(frozen=True)
class Subtask:
    """One leaf of the task graph: the six primitives on its own configuration space.

    Built once per task and shared by every run: the primitives hold settings and geometry, not
    run state (what a run changes lives in ``runner.TaskRun``)."""

    name: str
    space: ConfigurationSpace
    model: ObjectModel
    actions: ActionSpace
    inference: InferenceScheme
    selector: ActionSelector
    particles: int
    geometry: str


@dataclass(frozen=True)
class Arc:
    source: str  # qualified subtask (leaf or nested graph)
    dest: str  # qualified subtask or terminal state
    event: str
    settings: Any
    predicate: Predicate
    transfer: str = "auto"
    scope: str = ""  # qualified name of the graph the arc belongs to ("" = top level)
    index: int = 0  # position in its graph's arc list

    def describe(self) -> str:
        return self.event if self.settings is None else f"{self.event}={_plain(self.settings)}"


@dataclass
class TaskGraph:
    spec: TaskGraphSpec
    file: Path
    name: str
    object_model: ObjectModel
    target: np.ndarray | None
    probe: Probe
    workspace: Workspace
    subtasks: dict[str, Subtask]  # qualified leaf name -> Subtask
    graphs: dict[str, str]  # qualified nested-graph name -> qualified name of its start state
    states: list  # the `transitions` HierarchicalMachine state tree
    arcs: list[Arc]
    start: str
    terminals: list[str]
    policies: dict[str, list[str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def leaf_start(self, name: str) -> str:
        """The leaf a state starts in (descending nested graphs' start states)."""
        while name in self.graphs:
            name = self.graphs[name]
        return name

    def is_terminal(self, name: str) -> bool:
        return name.rsplit(SEP, 1)[-1] in self.terminals


def _plain(v: Any) -> Any:
    return v.model_dump() if hasattr(v, "model_dump") else v


def build_space(name: str, spec, table_height: float) -> ConfigurationSpace:
    ranges = spec.ranges()
    fixed = {"z": table_height, **spec.fixed}
    res = [spec.resolution.get(d, DEFAULT_RESOLUTION[d]) for d in ranges] if spec.resolution else None
    return ConfigurationSpace(
        name,
        tuple(ranges),
        np.array([r[0] for r in ranges.values()]),
        np.array([r[1] for r in ranges.values()]),
        fixed=fixed,
        resolution=res,
    )


def build_event(when: EventChoice, tolerance=None) -> tuple[str, Any, Predicate]:
    name = when.kind
    body = when.body
    settings = None if type(body).__name__ == "Empty" else body
    if name == "mass_within" and tolerance is not None:  # unset fields take the task's tolerance
        settings = type(tolerance)(radius=body.radius or tolerance.radius, at_least=body.at_least or tolerance.at_least)
    return name, settings, EVENT_REGISTRY.build(name, settings, None)


Resolver = Callable[[Path], TaskGraphSpec]


class _Builder:
    """Runtime objects of a resolved graph (engine/build/graph.py): the builder walks nothing itself."""

    def __init__(self, graph: ResolvedGraph) -> None:
        spec = graph.spec
        self.spec = spec
        self.graph = graph
        o = spec.object
        self.base = load_object((graph.file.parent / o.mesh).resolve(), o.units, o.up, rest_index(spec))
        self.models: dict[str, ObjectModel] = {"object": self.base}
        table = spec.scene.table_height
        p = spec.probe
        self.probe = Probe(p.radius, p.touch_speed, p.transit_speed, p.overhead)
        ws = spec.scene.workspace
        low = np.array([ws.x[0], ws.y[0], max(ws.z[0], table + self.probe.radius)])
        self.workspace = Workspace(low, np.array([ws.x[1], ws.y[1], ws.z[1]]), table)
        self.terminals = list(graph.terminals)
        self.subtasks: dict[str, Subtask] = {}
        self.arcs: list[Arc] = []

    def build(self) -> list:
        """Every subtask and arc; -> the state tree of the top level."""
        table = self.spec.scene.table_height
        spaces: dict[str, dict[str, ConfigurationSpace]] = {}
        for level in self.graph.levels.values():
            outer = spaces.get(level.parent, {}) if level.parent is not None else {}
            spaces[level.prefix] = {**outer, **{n: build_space(n, s, table) for n, s in level.own_spaces.items()}}
        for qname, (level, st) in self.graph.leaves.items():
            at = None if level.at is None else (*level.at, "subtasks", qname.rsplit(SEP, 1)[-1])
            self.subtasks[qname] = self.subtask(qname, st, spaces[level.prefix], at)
        events: dict[tuple[str, int], tuple] = {}
        for e in self.graph.edges:
            if (e.scope, e.index) not in events:
                events[e.scope, e.index] = build_event(e.when, self.spec.tolerance)
            ev, settings, pred = events[e.scope, e.index]
            self.arcs.append(Arc(e.source, e.dest, ev, settings, pred, e.transfer, e.scope, e.index))
        return self.states(self.graph.levels[""])

    def states(self, level: Level) -> list:
        """The `transitions` state tree of one graph level."""
        out: list = []
        for name, st in level.subtasks.items():
            inner = self.graph.levels.get(level.q(name)) if isinstance(st, NestedSubtaskSpec) else None
            if inner is None:
                out.append(name)
                continue
            start = self.graph.graphs[level.q(name)].rsplit(SEP, 1)[-1]
            out.append({"name": name, "children": self.states(inner) + self.terminals, "initial": start})
        return out

    def subtask(self, name: str, st: SubtaskSpec, spaces: dict, at: tuple | None = None) -> Subtask:
        """The six primitives of one leaf; ``at`` (its YAML path) places a builder's refusal."""
        space = spaces[st.space]
        ctx = BuildContext(self.probe, self.workspace, None, space, object=self.base)
        ctx.target = None if self.spec.object.target is None else np.array(self.spec.object.target, dtype=float)
        ctx.tolerance = self.spec.tolerance
        kind = st.model.kind
        if kind not in self.models:
            self.models[kind] = _make(MODELS, st.model, ctx, at and (*at, "model"))
        model = self.models[kind]
        ctx.model = model
        ctx.geometry = kind = self.kernel(st, model)
        actions = _make(ACTION_SPACES, st.actions, ctx, at and (*at, "actions"))
        inference = _make(INFERENCE, st.inference, ctx, at and (*at, "inference"))
        ctx.inference = inference
        selector = _make(SELECTORS, st.selection, ctx, at and (*at, "selection"))
        return Subtask(name, space, model, actions, inference, selector, st.particles, kind)

    def kernel(self, st: SubtaskSpec, model: ObjectModel) -> str:
        """Resolve `geometry: auto` and the grid resolution (from sigma_p, Section 6's noise):
        the grid's error is about a quarter cell (p99), so a cell no larger than sigma_p keeps it
        small against the measurement noise."""
        sigma_p = getattr(st.inference.body, "sigma_p", 0.005)
        longest = float(np.max(model.mesh.extents))
        res = st.grid_resolution or int(np.clip(np.ceil(1.2 * longest / sigma_p) + 6, 128, 160))
        if st.geometry == "exact":
            return "exact"
        if st.geometry == "auto" and model.grid_cell(res) > sigma_p:
            return "exact"
        model.grid_resolution = max(model.grid_resolution or 0, res)
        return "grid"


def _make(registry, chosen, ctx: BuildContext, at: tuple | None):
    """Build one choice; a builder's refusal (ValueError, TypeError) becomes a BuildError at
    the choice's YAML path, so the loader can report it at its line."""
    try:
        return registry.build(chosen.kind, chosen.body, ctx)
    except (ValueError, TypeError) as exc:
        raise BuildError(at and (*at, chosen.kind), f"{chosen.kind}: {exc}") from None


def build_task(
    spec: TaskGraphSpec, file: str | Path, resolve: Resolver | None = None, graph: ResolvedGraph | None = None
) -> TaskGraph:
    """Spec -> TaskGraph; loads the mesh (relative to ``file``) once and builds every primitive.

    ``graph`` is the spec's resolved graph (the loader passes the one its checks used); without
    it the spec is resolved here, ``resolve`` loading the spec of a nested graph's file.
    """
    file = Path(file)
    if graph is None:
        graph = resolve_graph(spec, file, None if resolve is None else (lambda p, name: (resolve(p), "")))
    b = _Builder(graph)
    states = b.build()
    target = None if spec.object.target is None else np.array(spec.object.target, dtype=float)
    return TaskGraph(
        spec,
        file,
        spec.name or file.stem,
        b.base,
        target,
        b.probe,
        b.workspace,
        b.subtasks,
        dict(graph.graphs),
        states + b.terminals,
        b.arcs,
        graph.start,
        b.terminals,
        dict(spec.policies),
        list(b.base.notes),
    )
