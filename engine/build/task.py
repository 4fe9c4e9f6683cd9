"""Build runtime objects from a validated spec, once; the spec, the runtime objects and the tools stay apart.

Nested graphs are flattened into qualified names ("FINE.A"): the statechart nests them, the
run loop looks subtasks up by the qualified name of the current leaf state.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from actsense.primitives.actions import ActionSpace, Probe, Workspace
from actsense.primitives.inference import InferenceScheme
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.selection import ActionSelector
from actsense.primitives.spaces import DEFAULT_RESOLUTION, FACE, ConfigurationSpace, Faces

from actsense.engine.build.events import Predicate
from actsense.engine.build.faces import face_choice
from actsense.engine.build.graph import SEP, Level, ResolvedGraph, resolve_graph
from actsense.engine.build.mesh_facts import load_object, rest_index
from actsense.engine.build.entry import BuildContext
from actsense.engine.build.registry import ACTION_SPACES, EVENT_REGISTRY, INFERENCE, MODELS, SELECTORS, BuildError
from actsense.engine.spec.models import Choice, NestedSubtaskSpec, SubtaskSpec, TaskGraphSpec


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


def build_space(name: str, spec, table_height: float, model: ObjectModel | None = None) -> ConfigurationSpace:
    """The ConfigurationSpace of a space spec; ``model`` (the task's object) gives the stable
    poses a face DOF ranges over."""
    ranges = spec.ranges()
    fixed = {"z": table_height, **spec.fixed}
    res = [spec.resolution.get(d, DEFAULT_RESOLUTION[d]) for d in ranges] if spec.resolution else None
    low = [r[0] for r in ranges.values()]
    high = [r[1] for r in ranges.values()]
    dofs = tuple(ranges)
    faces = None
    if spec.face is not None:
        if model is None:
            raise BuildError(None, f"space {name}: a face DOF needs the object model")
        transforms, probs = model.stable_poses
        try:
            numbers, prior = face_choice(spec.face, probs.tolist())
        except ValueError as exc:
            raise BuildError(None, f"space {name}: {exc}") from None
        kept = np.array(numbers) - 1
        faces = Faces(np.array(numbers), np.array(prior), transforms[kept], model.face_groups[kept] + 1)
        dofs += (FACE,)
        low.append(min(numbers) - 0.5)
        high.append(max(numbers) + 0.5)
        res = None if res is None else [*res, 1.0]
    return ConfigurationSpace(name, dofs, np.array(low), np.array(high), fixed=fixed, resolution=res, faces=faces)


def build_event(when: Choice, ctx: BuildContext | None = None) -> tuple[str, Any, Predicate]:
    """(name, settings, predicate) of an arc's event; ``ctx`` is the task's part of the context."""
    name = when.kind
    body = when.body
    settings = None if type(body).__name__ == "Empty" else body
    tolerance = None if ctx is None else ctx.tolerance
    if name == "mass_within" and tolerance is not None:  # unset fields take the task's tolerance
        settings = type(tolerance)(radius=body.radius or tolerance.radius, at_least=body.at_least or tolerance.at_least)
    return name, settings, EVENT_REGISTRY.build(name, settings, ctx)


@dataclass(frozen=True)
class Kernel:
    """The geometry kernel a subtask's filter and selector query: ``exact``, or ``grid`` with
    ``resolution`` cells along the object's longest side."""

    kind: str
    resolution: int | None = None


def choose_kernel(st: SubtaskSpec, model: ObjectModel) -> Kernel:
    """Resolve `geometry: auto` and the grid resolution (from sigma_p, Section 6's noise): the
    grid's error is about a quarter cell (p99), so a cell no larger than sigma_p keeps it small
    against the measurement noise."""
    sigma_p = getattr(st.inference.body, "sigma_p", 0.005)
    longest = float(np.max(model.surface.extents))
    res = st.grid_resolution or int(np.clip(np.ceil(1.2 * longest / sigma_p) + 6, 128, 160))
    if st.geometry == "exact":
        return Kernel("exact")
    if st.geometry == "auto" and model.grid_cell(res) > sigma_p:
        return Kernel("exact")
    return Kernel("grid", res)


def _with_grid(model: ObjectModel, resolution: int | None) -> ObjectModel:
    """``model`` for subtasks whose grid kernel has ``resolution`` cells (the finest any of them
    asks for); a copy, so the model the builders made stays as they made it."""
    if resolution is None:
        return model
    out = copy.copy(model)
    out.grid_resolution = resolution
    return out


Resolver = Callable[[Path], TaskGraphSpec]


class _Builder:
    """Runtime objects of a resolved graph (engine/build/graph.py): the builder walks nothing itself."""

    def __init__(self, graph: ResolvedGraph) -> None:
        spec = graph.spec
        self.spec = spec
        self.graph = graph
        o = spec.object
        self.base = load_object((graph.file.parent / o.mesh).resolve(), o.units, o.up, rest_index(spec))
        table = spec.scene.table_height
        p = spec.probe
        self.probe = Probe(p.radius, p.touch_speed, p.transit_speed, p.overhead)
        ws = spec.scene.workspace
        low = np.array([ws.x[0], ws.y[0], max(ws.z[0], table + self.probe.radius)])
        self.workspace = Workspace(low, np.array([ws.x[1], ws.y[1], ws.z[1]]), table)
        target = None if o.target is None else np.array(o.target, dtype=float)
        self.ctx = BuildContext(self.probe, self.workspace, self.base, target, spec.tolerance)
        self.terminals = list(graph.terminals)

    def at(self, qname: str, level: Level) -> tuple | None:
        """The YAML path of a leaf (None: it comes from another file)."""
        return None if level.at is None else (*level.at, "subtasks", qname.rsplit(SEP, 1)[-1])

    def build(self) -> tuple[dict[str, Subtask], list[Arc], list]:
        """Every subtask and arc, and the state tree of the top level."""
        table = self.spec.scene.table_height
        spaces: dict[str, dict[str, ConfigurationSpace]] = {}
        for level in self.graph.levels.values():
            outer = spaces.get(level.parent, {}) if level.parent is not None else {}
            own = {n: build_space(n, s, table, self.base) for n, s in level.own_spaces.items()}
            spaces[level.prefix] = {**outer, **own}
        models, kernels = self.models()
        subtasks = {
            qname: self.subtask(
                qname, st, spaces[level.prefix][st.space], models[st.model.kind], kernels[qname], self.at(qname, level)
            )
            for qname, (level, st) in self.graph.leaves.items()
        }
        events: dict[tuple[str, int], tuple] = {}
        arcs = []
        for e in self.graph.edges:
            if (e.scope, e.index) not in events:
                events[e.scope, e.index] = build_event(e.when, self.ctx)
            ev, settings, pred = events[e.scope, e.index]
            arcs.append(Arc(e.source, e.dest, ev, settings, pred, e.transfer, e.scope, e.index))
        return subtasks, arcs, self.states(self.graph.levels[""])

    def models(self) -> tuple[dict[str, ObjectModel], dict[str, Kernel]]:
        """(model kind -> the object model every leaf naming it shares, leaf -> its kernel): one
        model per kind, its grid as fine as the finest any of its leaves asks for."""
        built: dict[str, ObjectModel] = {}
        kernels: dict[str, Kernel] = {}
        for qname, (level, st) in self.graph.leaves.items():
            kind = st.model.kind
            if kind not in built:
                at = self.at(qname, level)
                built[kind] = _make(MODELS, st.model, self.ctx, at and (*at, "model"))
            kernels[qname] = choose_kernel(st, built[kind])
        finest: dict[str, int] = {}
        for qname, (_, st) in self.graph.leaves.items():
            if kernels[qname].kind == "grid":
                kind = st.model.kind
                finest[kind] = max(finest.get(kind, 0), kernels[qname].resolution)
        return {kind: _with_grid(m, finest.get(kind)) for kind, m in built.items()}, kernels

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

    def subtask(
        self,
        name: str,
        st: SubtaskSpec,
        space: ConfigurationSpace,
        model: ObjectModel,
        kernel: Kernel,
        at: tuple | None,
    ) -> Subtask:
        """The primitives of one leaf on its shared ``model`` and its ``kernel``; ``at`` (its
        YAML path) places a builder's refusal."""
        ctx = replace(self.ctx, space=space, model=model, geometry=kernel.kind)
        actions = _make(ACTION_SPACES, st.actions, ctx, at and (*at, "actions"))
        inference = _make(INFERENCE, st.inference, ctx, at and (*at, "inference"))
        selector = _make(SELECTORS, st.selection, replace(ctx, inference=inference), at and (*at, "selection"))
        return Subtask(name, space, model, actions, inference, selector, st.particles, kernel.kind)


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
    subtasks, arcs, states = b.build()
    return TaskGraph(
        spec,
        file,
        spec.name or file.stem,
        b.base,
        b.ctx.target,
        b.probe,
        b.workspace,
        subtasks,
        dict(graph.graphs),
        states + b.terminals,
        arcs,
        graph.start,
        b.terminals,
        dict(spec.policies),
        list(b.base.notes),
    )
