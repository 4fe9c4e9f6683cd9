"""Build runtime objects from a validated spec, once (STYLE 1: spec, runtime, tools apart)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from actsense.primitives.actions import ActionSpace, Probe, Workspace
from actsense.primitives.inference import InferenceScheme
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.selection import ActionSelector
from actsense.primitives.spaces import ConfigurationSpace

from .events import Predicate
from .registry import ACTION_SPACES, EVENT_REGISTRY, INFERENCE, MODELS, SELECTORS, BuildContext
from .spec import TERMINALS, EventChoice, MassWithinChoice, SubtaskSpec, TaskGraphSpec


@dataclass
class Subtask:
    """One node of the task graph: the six primitives on its own configuration space."""

    name: str
    space: ConfigurationSpace
    model: ObjectModel
    actions: ActionSpace
    inference: InferenceScheme
    selector: ActionSelector
    particles: int
    geometry: str


@dataclass
class Arc:
    source: str  # a subtask name or "*"
    dest: str
    event: str
    settings: Any
    predicate: Predicate

    def describe(self) -> str:
        return self.event if self.settings is None else f"{self.event}={_plain(self.settings)}"


@dataclass
class TaskGraph:
    spec: TaskGraphSpec
    file: Path
    name: str
    object_model: ObjectModel
    target: np.ndarray
    probe: Probe
    workspace: Workspace
    spaces: dict[str, ConfigurationSpace]
    subtasks: dict[str, Subtask]
    arcs: list[Arc]
    start: str
    terminals: list[str]
    notes: list[str] = field(default_factory=list)


def _plain(v: Any) -> Any:
    if hasattr(v, "model_dump"):
        return v.model_dump()
    return v


def build_space(name: str, spec, table_height: float) -> ConfigurationSpace:
    ranges = spec.ranges()
    fixed = {"z": table_height, **spec.fixed}
    res = None
    if spec.resolution:
        from actsense.primitives.spaces import DEFAULT_RESOLUTION

        res = [spec.resolution.get(d, DEFAULT_RESOLUTION[d]) for d in ranges]
    return ConfigurationSpace(
        name, tuple(ranges), np.array([r[0] for r in ranges.values()]), np.array([r[1] for r in ranges.values()]),
        fixed=fixed, resolution=res,
    )


def default_arcs(spec: TaskGraphSpec, start: str) -> list[dict]:
    """A graph without arcs: localized on the tolerance from every subtask."""
    return [{"from": "*", "to": "localized", "when": MassWithinChoice(mass_within=spec.tolerance)}]


def build_event(when: EventChoice) -> tuple[str, Any, Predicate]:
    name = when.kind
    body = when.body
    settings = None if type(body).__name__ == "Empty" else body
    return name, settings, EVENT_REGISTRY.build(name, settings, None)


def build_task(spec: TaskGraphSpec, file: str | Path) -> TaskGraph:
    """Spec -> TaskGraph; loads the mesh (relative to ``file``) and builds every primitive."""
    file = Path(file)
    mesh_path = (file.parent / spec.object.mesh).resolve()
    base = ObjectModel.from_file(mesh_path, name="object")
    table = spec.scene.table_height
    probe = Probe(spec.probe.radius, spec.probe.touch_speed, spec.probe.transit_speed, spec.probe.overhead)
    ws = spec.scene.workspace
    low = np.array([ws.x[0], ws.y[0], max(ws.z[0], table + probe.radius)])
    high = np.array([ws.x[1], ws.y[1], ws.z[1]])
    workspace = Workspace(low, high, table)
    spaces = {name: build_space(name, s, table) for name, s in spec.spaces.items()}
    models: dict[str, ObjectModel] = {"object": base}
    subtasks: dict[str, Subtask] = {}
    for name, st in spec.subtasks.items():
        subtasks[name] = build_subtask(name, st, spaces, models, probe, workspace, spec)
    start = spec.start or next(iter(spec.subtasks))
    raw_arcs = [a.model_dump(by_alias=True) | {"when": a.when} for a in spec.arcs] if spec.arcs else default_arcs(spec, start)
    arcs = []
    for a in raw_arcs:
        ev, settings, pred = build_event(a["when"])
        arcs.append(Arc(a["from"], a["to"], ev, settings, pred))
    terminals = list(TERMINALS) + [t for t in spec.terminals if t not in TERMINALS]
    return TaskGraph(
        spec, file, spec.name or file.stem, base, np.array(spec.object.target, dtype=float), probe, workspace,
        spaces, subtasks, arcs, start, terminals, list(base.notes),
    )


def build_subtask(name: str, st: SubtaskSpec, spaces, models, probe, workspace, spec: TaskGraphSpec) -> Subtask:
    kind = st.model.kind
    if kind not in models:
        models[kind] = MODELS.build(kind, models["object"], None)
    model = models[kind]
    space = spaces[st.space]
    ctx = BuildContext(probe, workspace, model, space, st.geometry)
    actions = ACTION_SPACES.build(st.actions.kind, st.actions.body, ctx)
    inference = INFERENCE.build(st.inference.kind, st.inference.body, ctx)
    ctx.inference = inference
    ctx.target = np.array(spec.object.target, dtype=float)
    ctx.tolerance = spec.tolerance
    selector = SELECTORS.build(st.selection.kind, st.selection.body, ctx)
    return Subtask(name, space, model, actions, inference, selector, st.particles, st.geometry)
