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

from .events import Predicate
from .registry import ACTION_SPACES, EVENT_REGISTRY, INFERENCE, MODELS, SELECTORS, BuildContext
from .spec import TERMINALS, EventChoice, MassWithinChoice, NestedSubtaskSpec, SubtaskSpec, TaskGraphSpec

SEP = "."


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
        name, tuple(ranges), np.array([r[0] for r in ranges.values()]), np.array([r[1] for r in ranges.values()]),
        fixed=fixed, resolution=res,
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
    def __init__(self, spec: TaskGraphSpec, file: Path, resolve: Resolver | None) -> None:
        self.spec = spec
        self.resolve = resolve
        mesh_path = (file.parent / spec.object.mesh).resolve()
        self.base = ObjectModel.from_file(mesh_path, name="object")
        self.models: dict[str, ObjectModel] = {"object": self.base}
        table = spec.scene.table_height
        p = spec.probe
        self.probe = Probe(p.radius, p.touch_speed, p.transit_speed, p.overhead)
        ws = spec.scene.workspace
        low = np.array([ws.x[0], ws.y[0], max(ws.z[0], table + self.probe.radius)])
        self.workspace = Workspace(low, np.array([ws.x[1], ws.y[1], ws.z[1]]), table)
        self.terminals = list(TERMINALS) + [t for t in spec.terminals if t not in TERMINALS]
        self.subtasks: dict[str, Subtask] = {}
        self.graphs: dict[str, str] = {}
        self.arcs: list[Arc] = []

    def graph(self, prefix: str, spaces_spec: dict, subtasks: dict, arcs, start: str | None, base_dir: Path,
              outer_spaces: dict) -> tuple[list, str]:
        """Build one (possibly nested) graph -> (state tree list, qualified start)."""
        q = (lambda n: f"{prefix}{SEP}{n}" if prefix else n)
        table = self.spec.scene.table_height
        spaces = dict(outer_spaces)
        spaces.update({n: build_space(n, s, table) for n, s in spaces_spec.items()})
        states: list = []
        for name, st in subtasks.items():
            if isinstance(st, NestedSubtaskSpec):
                g = st.graph
                inner_dir = base_dir
                if g.file is not None:
                    if self.resolve is None:
                        raise ValueError(f"subtask {q(name)}: nested graph files need a resolver")
                    path = (base_dir / g.file).resolve()
                    inner = self.resolve(path)
                    g_spaces, g_subtasks, g_arcs, g_start = inner.spaces, inner.subtasks, inner.arcs, inner.start
                    inner_dir = path.parent
                else:
                    g_spaces, g_subtasks, g_arcs, g_start = g.spaces, g.subtasks, g.arcs, g.start
                children, inner_start = self.graph(q(name), g_spaces, g_subtasks, g_arcs, g_start, inner_dir, spaces)
                children += self.terminals
                self.graphs[q(name)] = inner_start
                states.append({"name": name, "children": children, "initial": inner_start.rsplit(SEP, 1)[-1]})
            else:
                self.subtasks[q(name)] = self.subtask(q(name), st, spaces)
                states.append(name)
        first = start or next(iter(subtasks))
        raw = arcs if arcs is not None else [
            {"from": "*", "to": "localized", "when": MassWithinChoice()}]
        for i, a in enumerate(raw):
            a = a if isinstance(a, dict) else {"from": a.from_, "to": a.to, "when": a.when, "transfer": a.transfer}
            ev, settings, pred = build_event(a["when"], self.spec.tolerance)
            sources = list(subtasks) if a["from"] == "*" else [a["from"]]
            for src in sources:
                self.arcs.append(Arc(q(src), q(a["to"]), ev, settings, pred, a.get("transfer", "auto"), prefix, i))
        return states, q(first)

    def subtask(self, name: str, st: SubtaskSpec, spaces: dict) -> Subtask:
        kind = st.model.kind
        if kind not in self.models:
            self.models[kind] = MODELS.build(kind, self.base, None)
        model = self.models[kind]
        space = spaces[st.space]
        kind = self.kernel(st, model)
        ctx = BuildContext(self.probe, self.workspace, model, space, kind)
        ctx.object = self.base
        ctx.target = None if self.spec.object.target is None else np.array(self.spec.object.target, dtype=float)
        ctx.tolerance = self.spec.tolerance
        actions = ACTION_SPACES.build(st.actions.kind, st.actions.body, ctx)
        inference = INFERENCE.build(st.inference.kind, st.inference.body, ctx)
        ctx.inference = inference
        selector = SELECTORS.build(st.selection.kind, st.selection.body, ctx)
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


def build_task(spec: TaskGraphSpec, file: str | Path, resolve: Resolver | None = None) -> TaskGraph:
    """Spec -> TaskGraph; loads the mesh (relative to ``file``) and builds every primitive.

    ``resolve`` loads the spec of a nested graph's file (the loader passes one that reports
    that file's problems with its own lines).
    """
    file = Path(file)
    b = _Builder(spec, file, resolve)
    states, start = b.graph("", spec.spaces, spec.subtasks, spec.arcs, spec.start, file.parent, {})
    target = None if spec.object.target is None else np.array(spec.object.target, dtype=float)
    return TaskGraph(
        spec, file, spec.name or file.stem, b.base, target, b.probe, b.workspace, b.subtasks, b.graphs,
        states + b.terminals, b.arcs, start, b.terminals, dict(spec.policies), list(b.base.notes),
    )
